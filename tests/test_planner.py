"""Resource planning from the cluster's nodes; plans that cannot be placed fail at once."""

import pytest

from byot_ray.config import RuntimeConfig
from byot_ray.runtime.planner import PlacementError, plan_resources


def test_a_two_core_laptop_splits_its_cpus():
    plan = plan_resources([{"CPU": 2.0}], 5, RuntimeConfig())
    assert plan.teacher.num_cpus * 5 + plan.distiller.num_cpus + plan.evaluator.num_cpus <= 2.0
    assert plan.teacher.torch_threads == 1
    assert plan.distiller.num_gpus == 0 and plan.distiller.torch_threads == 2  # teachers idle while it runs
    assert plan.notes


def test_a_large_cluster_gives_whole_cpus_and_the_gpu_to_the_distiller():
    nodes = [{"CPU": 32.0}, {"CPU": 32.0}, {"CPU": 8.0, "GPU": 1.0}]
    plan = plan_resources(nodes, 40, RuntimeConfig())
    assert plan.teacher.num_cpus == 1 and plan.distiller.num_gpus == 1 and plan.distiller.num_cpus == 1


def test_too_many_cpus_asked_names_the_shortfall():
    with pytest.raises(PlacementError, match=r"needs 22 CPUs but the cluster has 2 \(short by 20\)"):
        plan_resources([{"CPU": 2.0}], 5, RuntimeConfig(teacher_cpus=4, distiller_cpus=1, evaluator_cpus=1))


def test_a_gpu_asked_of_a_cpu_cluster_is_refused():
    with pytest.raises(PlacementError, match="GPUs but the cluster has 0"):
        plan_resources([{"CPU": 16.0}], 2, RuntimeConfig(distiller_gpus=1))


def test_an_actor_larger_than_any_node_is_refused():
    # 8 CPUs in total, but no single node can hold a 6-CPU teacher
    with pytest.raises(PlacementError, match="no node can hold the teacher"):
        plan_resources([{"CPU": 4.0}, {"CPU": 4.0}], 1, RuntimeConfig(teacher_cpus=6, distiller_cpus=0.5,
                                                                        evaluator_cpus=0.5))


def test_no_room_at_all_for_teachers():
    with pytest.raises(PlacementError, match="cluster too small"):
        plan_resources([{"CPU": 0.5}], 40, RuntimeConfig())


def test_one_gpu_is_shared_by_the_teachers_and_the_distiller():
    plan = plan_resources([{"CPU": 16.0, "GPU": 1.0}], 18, RuntimeConfig())
    assert plan.distiller.num_gpus == 0.2
    assert plan.teacher.num_gpus * 18 + plan.distiller.num_gpus <= 1.0 + 1e-9
    assert plan.teacher.num_gpus > 0
    cpu_only = plan_resources([{"CPU": 16.0, "GPU": 1.0}], 18, RuntimeConfig(teacher_gpus=0, distiller_gpus=0))
    assert cpu_only.teacher.num_gpus == 0 and cpu_only.distiller.num_gpus == 0


def test_threads_follow_the_phase_on_a_small_machine():
    """Fine-tuning and distillation alternate: one teacher on 2 cores fine-tunes with both
    (the distiller's reserved CPU is idle meanwhile) and the distiller then uses both too;
    five teachers on 2 cores keep one thread each (more would oversubscribe)."""
    one = plan_resources([{"CPU": 2.0}], 1, RuntimeConfig())
    assert one.teacher.num_cpus == 1.0 and one.teacher.torch_threads == 2
    assert one.distiller.torch_threads == 2
    assert any("2 torch threads" in n for n in one.notes)
    assert plan_resources([{"CPU": 2.0}], 2, RuntimeConfig()).teacher.torch_threads == 1
    assert plan_resources([{"CPU": 2.0}], 1, RuntimeConfig(torch_threads=1)).teacher.torch_threads == 1
    big = plan_resources([{"CPU": 64.0}], 8, RuntimeConfig())  # whole CPUs each: threads = CPUs
    assert big.teacher.num_cpus == big.teacher.torch_threads == 7


SHAPES = {  # issue 13's table of cluster shapes
    "1 x 2 CPUs": [{"CPU": 2.0}],
    "1 x (16 CPUs + 1 GPU)": [{"CPU": 16.0, "GPU": 1.0}],
    "4 x (64 CPUs + 1 GPU)": [{"CPU": 64.0, "GPU": 1.0}] * 4,
    "4 x 64 CPUs + one 8-CPU GPU node": [{"CPU": 64.0}] * 4 + [{"CPU": 8.0, "GPU": 1.0}],
    "16 x (32 CPUs + 4 GPUs)": [{"CPU": 32.0, "GPU": 4.0}] * 16,
}
SUITE_GAMES = {"atari40": 40, "atari18": 18, "minatar5": 5}


@pytest.mark.parametrize("shape", list(SHAPES))
@pytest.mark.parametrize("suite", list(SUITE_GAMES))
def test_every_cluster_shape_gets_a_placeable_plan(shape, suite):
    """Every shape x suite places (first-fit over the nodes), reserves at least 90% of the
    CPUs and holds every GPU node, and the plan says what it reserves. Teachers are sized
    per node where equal ones leave CPUs over (Atari-18, MinAtar-5 on large nodes). Two
    limits are arithmetic, asserted as they are: an actor sits on one node, so MinAtar-5's
    7 actors cannot reserve 16 nodes (at most 6 of them: 37.5%); and an actor takes at
    most one GPU, so 16 x 4 GPUs give each GPU-capable actor (teachers + distiller) one."""
    from byot_ray.runtime.planner import check_fits

    nodes, teachers = SHAPES[shape], SUITE_GAMES[suite]
    plan = plan_resources(nodes, teachers, RuntimeConfig())
    used = check_fits(plan, nodes)
    assert sum(u["teachers"] for u in used) == teachers
    reserved_cpus = sum(u["CPU"] for u in used)
    gpu_nodes = [i for i, n in enumerate(nodes) if n.get("GPU")]
    if (shape, suite) == ("16 x (32 CPUs + 4 GPUs)", "minatar5"):  # one node per teacher, the central on a 6th
        assert reserved_cpus == 5 * 32 + 2 and [u["teachers"] for u in used].count(1) == 5
        assert sum(1 for i in gpu_nodes if used[i]["GPU"] > 0) == 6
    else:
        assert reserved_cpus / plan.cluster_cpus >= 0.90, (shape, suite, reserved_cpus, plan.describe())
        assert all(used[i]["GPU"] > 0 for i in gpu_nodes), (shape, suite, used)  # every GPU node used
    if shape == "16 x (32 CPUs + 4 GPUs)":  # 64 GPUs, teachers + 1 GPU actors: one whole GPU each
        assert all(t.num_gpus == 1.0 for t in plan.teachers) and plan.distiller.num_gpus == 1.0
        assert sum(u["GPU"] for u in used) == teachers + 1
    elif gpu_nodes and plan.teacher.num_gpus:
        assert sum(u["GPU"] for u in used) >= 0.66 * sum(n["GPU"] for n in nodes)
    # the distiller's threads use its node's CPUs while the teachers wait (a GPU distiller: a GPU node's)
    d_node = max(n["CPU"] for n in nodes if n.get("GPU", 0) >= plan.distiller.num_gpus)
    assert plan.distiller.torch_threads == (2 if d_node == 2 else d_node)
    assert all(t.torch_threads == max(1, int(t.num_cpus)) for t in plan.teachers) or plan.cluster_cpus < teachers + 2
    if len(nodes) > 1 or gpu_nodes:
        assert any("reserves" in n and "teachers per node" in n for n in plan.notes)


def test_teachers_sized_per_node_split_each_nodes_cpus():
    """Known answer: 18 teachers on 4 x 64 CPUs. Equal whole-CPU teachers (12 each, 5 a
    node at most) reserved 218 of 256 CPUs; sized per node, the distiller's node (62
    free) holds 4 teachers of 15-16 CPUs, two nodes 5 of 12-13, one 4 of 16: all 256."""
    nodes = [{"CPU": 64.0}] * 4
    plan = plan_resources(nodes, 18, RuntimeConfig())
    cpus = sorted(t.num_cpus for t in plan.teachers)
    assert sum(cpus) + plan.distiller.num_cpus + plan.evaluator.num_cpus == 256
    assert cpus == [12.0] * 2 + [13.0] * 8 + [15.0] * 2 + [16.0] * 6, cpus  # 4 + 5 + 5 + 4 a node
    assert plan.teacher.num_cpus == 12 and "12-16 CPU" in plan.describe()
    assert any("teachers sized per node: 254 CPUs for 18 teachers instead of 216 with 12 each" in n
               for n in plan.notes), plan.notes
    # set by hand, or too small a cluster for whole CPUs: every teacher equal, as before
    assert plan_resources(nodes, 18, RuntimeConfig(teacher_cpus=4)).per_teacher is None
    assert plan_resources([{"CPU": 2.0}], 5, RuntimeConfig()).per_teacher is None


def test_atari40_on_four_gpu_nodes_puts_teachers_on_every_gpu():
    """The plan our Atari-40 target assumes: it used to fail ("no node can hold the
    teacher": 0.075 GPU each left no whole GPU for the distiller)."""
    plan = plan_resources([{"CPU": 64.0, "GPU": 1.0}] * 4, 40, RuntimeConfig())
    assert plan.teacher.num_cpus == 6 and plan.teacher.num_gpus == 0.08 and plan.distiller.num_gpus == 0.2
    assert any("every GPU node also holds teachers" in n for n in plan.notes)
