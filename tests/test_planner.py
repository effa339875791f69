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
