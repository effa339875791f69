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
    """Every shape x suite places (first-fit over the nodes), and the plan says what it
    reserves. Known limits of one bundle shape for every teacher, asserted as they are:
    a GPU node with too few CPUs for the teachers gets the distiller only; 16 x 4 GPUs
    have more GPUs than actors (a teacher takes at most one); first-fit packs MinAtar-5's
    5 teachers onto 3 of 4 GPU nodes; whole-CPU teachers leave
    CPUs unreserved when the teachers do not divide the nodes (Atari-18, MinAtar-5 on
    the large shapes)."""
    from byot_ray.runtime.planner import check_fits

    nodes, teachers = SHAPES[shape], SUITE_GAMES[suite]
    plan = plan_resources(nodes, teachers, RuntimeConfig())
    used = check_fits(plan, nodes)
    assert sum(u["teachers"] for u in used) == teachers
    cpu_share = sum(u["CPU"] for u in used) / plan.cluster_cpus
    gpu_nodes = [i for i, n in enumerate(nodes) if n.get("GPU")]
    if suite == "atari40" and shape != "16 x (32 CPUs + 4 GPUs)":
        assert cpu_share >= 0.90, (shape, suite, cpu_share)
    if shape == "16 x (32 CPUs + 4 GPUs)":  # 64 GPUs, teachers + 1 actors: one whole GPU each
        assert plan.teacher.num_gpus == 1.0 and plan.distiller.num_gpus == 1.0
    elif suite == "minatar5" and len(gpu_nodes) > 1:  # first-fit packs 5 teachers on 3 of 4 nodes
        assert sum(1 for i in gpu_nodes if used[i]["GPU"] > 0) == 3
    else:
        assert all(used[i]["GPU"] > 0 for i in gpu_nodes), (shape, suite, used)  # every GPU used
    if nodes[0].get("CPU", 0) >= 16:  # the distiller's threads use its node while teachers wait
        assert plan.distiller.torch_threads >= 16
    if len(nodes) > 1 or gpu_nodes:
        assert any("reserves" in n and "teachers per node" in n for n in plan.notes)


def test_atari40_on_four_gpu_nodes_puts_teachers_on_every_gpu():
    """The plan our Atari-40 target assumes: it used to fail ("no node can hold the
    teacher": 0.075 GPU each left no whole GPU for the distiller)."""
    plan = plan_resources([{"CPU": 64.0, "GPU": 1.0}] * 4, 40, RuntimeConfig())
    assert plan.teacher.num_cpus == 6 and plan.teacher.num_gpus == 0.08 and plan.distiller.num_gpus == 0.2
    assert any("every GPU node also holds teachers" in n for n in plan.notes)
