"""The CUDA path (``pytest -m gpu``; without a GPU every test here skips with "no GPU"):
the distiller on ``cuda`` lowers the KL by what it does on CPU, teachers with the
planner's fractional GPU shares land on the real device beside the distiller, and a
checkpoint moves from GPU to CPU and back. ``benchmarks/gpu_check.py`` runs these as its
``gpu_tests`` part."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from byot_ray.config import DistillConfig, load_config, to_dict
from byot_ray.learning.distill import GameData, PolicyDistiller
from byot_ray.learning.models import build_model

pytestmark = pytest.mark.gpu
ROOT = Path(__file__).resolve().parent.parent

# How far the KL drop of the same distillation call (same start, same minibatches) may be
# from the CPU's, relative to it. fp32 on CUDA runs convolutions in TF32 by default
# (torch.backends.cudnn.allow_tf32); bf16 rounds in cuBLAS/cuDNN where the CPU rounds in
# oneDNN. For scale: on CPU, bf16 against fp32 differed by 0.2% at this size.
KL_DROP_TOLERANCE = {"fp32": 0.02, "bf16": 0.05}


def _atari_data(n: int = 256, seed: int = 0) -> list[GameData]:
    """Two games of random Atari-shaped states labelled by a fixed, peaked teacher."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    teacher = build_model("nature_cnn", (4, 84, 84), 18)
    with torch.no_grad():  # a large-gain policy head: a state-dependent, peaked target
        for m in teacher.modules():
            if isinstance(m, torch.nn.Linear) and m.out_features == 18:
                torch.nn.init.normal_(m.weight, std=0.5)
    data = []
    for g in range(2):
        obs = torch.randint(0, 256, (n, 4, 84, 84), dtype=torch.uint8, generator=gen)
        with torch.no_grad():
            logits, values = teacher(obs)
        data.append(GameData(f"game{g}", g, obs, logits, values))
    return data


def _distill(device: str, precision: str, init: dict, data: list[GameData]) -> tuple[dict, PolicyDistiller]:
    model = build_model("nature_cnn", (4, 84, 84), 18)
    model.load_state_dict(init)
    core = PolicyDistiller(model, DistillConfig(steps=8, minibatches=4), device, seed=0, precision=precision)
    return core.distill(data), core


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_distillation_on_cuda_lowers_the_kl_as_on_cpu(precision):
    data = _atari_data()
    torch.manual_seed(1)
    init = build_model("nature_cnn", (4, 84, 84), 18).state_dict()
    cpu, _ = _distill("cpu", precision, init, data)
    gpu, core = _distill("cuda", precision, init, data)
    np.testing.assert_allclose(gpu["kl_before"], cpu["kl_before"], rtol=1e-2)  # the same start (TF32 convolutions)
    drop_cpu, drop_gpu = cpu["kl_before"] - cpu["kl"], gpu["kl_before"] - gpu["kl"]
    assert np.all(drop_cpu > 0.5 * cpu["kl_before"]), cpu  # the call really distils
    rel = np.abs(drop_gpu - drop_cpu) / drop_cpu
    assert np.all(rel <= KL_DROP_TOLERANCE[precision]), (precision, drop_cpu, drop_gpu, rel)
    # the student stays float32 on the device, its Adam state too (bf16 is autocast only)
    assert {(p.device.type, p.dtype) for p in core.model.parameters()} == {("cuda", torch.float32)}
    assert {(v.device.type, v.dtype) for s in core.optimizer.state.values() for k, v in s.items()
            if k != "step"} == {("cuda", torch.float32)}


def test_planner_puts_teachers_with_fractional_gpu_shares_on_the_device(tmp_path):
    """On one GPU the planner gives the distiller 0.2 of it and each teacher a share of the
    rest; Ray places them by those shares, so every actor's network is on the same real
    device, and a fine-tuning phase (smoke size: 8 envs x 16 steps kept) and a
    distillation run there."""
    ray = pytest.importorskip("ray")
    pytest.importorskip("minatar")
    from byot_ray.algorithms.byot import BYOT
    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.runtime.actors import Actors
    from byot_ray.runtime.connect import alive_nodes
    from byot_ray.runtime.planner import plan_resources, reserve

    games = ["breakout", "asterix"]
    cfg = load_config(ROOT / "configs/smoke.yaml", [f"games=[{', '.join(games)}]", f"output_dir={tmp_path}"])
    ray.init(address="local", num_cpus=min(4, os.cpu_count() or 1), num_gpus=1, include_dashboard=False,
             logging_level="ERROR")
    try:
        plan = plan_resources(alive_nodes(), len(games), cfg.runtime)
        assert plan.distiller.num_gpus == 0.2 and all(0 < t.num_gpus < 1 for t in plan.teachers), plan.describe()
        actors = Actors(cfg, games, ModelShape.for_games(cfg, games), plan, reserve(plan, 60),
                        tag="byot_ray-gpu-test", algorithm=BYOT)
        actors.wait_ready(120)

        def where(actor, model):  # the actor's network's device and the GPU Ray gave it
            return ray.get(actor.__ray_call__.remote(
                lambda self: (str(next(model(self).parameters()).device), [str(g) for g in ray.get_gpu_ids()])))

        teacher_devices = [where(a, lambda self: self.finetuner.model) for a in actors.per_game]
        distiller_device = where(actors.central, lambda self: self.model)
        assert {d for d, _ in teacher_devices} == {"cuda:0"} and distiller_device[0] == "cuda:0"
        assert len({tuple(g) for _, g in teacher_devices + [distiller_device]}) == 1  # one GPU, shared
        ray.get(actors.central.begin.remote())
        student = ray.get(actors.central.weights.remote())
        tables = []
        for actor in actors.per_game:
            metrics, table = actor.finetune.options(num_returns=2).remote(student)
            assert ray.get(metrics)["env_steps"] > 0
            tables.append(table)
        _, metrics = ray.get(actors.central.distill.options(num_returns=2).remote(tables))
        assert metrics["steps"] == cfg.distill.steps and metrics["transitions"] == len(games) * 8 * 16
        assert all(np.isfinite(metrics[f"kl/{g}"]) for g in games), metrics
    finally:
        ray.shutdown()


@pytest.mark.parametrize("written_on, resumed_on", [("cuda", "cpu"), ("cpu", "cuda")])
def test_a_checkpoint_written_on_one_device_resumes_on_the_other(tmp_path, written_on, resumed_on):
    """The distiller's state goes through a real checkpoint file: the student and its Adam
    state arrive unchanged on the other device, and the next distillation call there gives
    what it gives on the device that wrote it."""
    from byot_ray.learning.checkpoint import load_checkpoint, rng_state, save_checkpoint
    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.runtime.distiller import Distiller

    cfg = to_dict(load_config(ROOT / "configs/smoke.yaml", ["distill.steps=3"]))
    shape = ModelShape((10, 10, 10), 6, 1)
    gen = torch.Generator().manual_seed(0)
    data = [GameData("breakout", 0, torch.randint(0, 2, (128, 10, 10, 10), dtype=torch.uint8, generator=gen),
                     torch.randn(128, 6, generator=gen) * 3, torch.randn(128, generator=gen))]
    src = Distiller(cfg, shape, seed=0, torch_threads=1, device=written_on)
    src.begin()
    src.core.distill(data)
    path = save_checkpoint(tmp_path, {"iteration": 1, "env_steps_per_game": 0, "rng": rng_state(), **src.get_state()})
    dst = Distiller(cfg, shape, seed=1, torch_threads=1, device=resumed_on)  # another seed: all of it must load
    dst.set_state(load_checkpoint(path))
    for k, v in src.weights().items():
        assert torch.equal(dst.weights()[k], v), k
    src_state, dst_state = src.core.optimizer.state_dict()["state"], dst.core.optimizer.state_dict()["state"]
    for i, s in src_state.items():
        assert int(dst_state[i]["step"]) == int(s["step"])
        for k in ("exp_avg", "exp_avg_sq"):
            assert dst_state[i][k].device.type == resumed_on
            assert torch.equal(dst_state[i][k].cpu(), s[k].cpu()), (i, k)
    # the same minibatches next (the sampler's state came along); only rounding differs
    after_src, after_dst = src.core.distill(data), dst.core.distill(data)
    np.testing.assert_allclose(after_dst["kl"], after_src["kl"], rtol=1e-2)
    assert after_dst["steps"] == 3 and int(next(iter(dst.core.optimizer.state.values()))["step"]) == 6
