"""``model.precision``: bf16 autocast in the learners' forward/backward only.

Known answers: under ``bf16`` every Linear/Conv output of a PPO update, a multi-task update
and a distillation step is bfloat16, and every one while acting, relabelling the final batch
or measuring the KL is float32; the weights, their gradients and Adam's moments stay float32;
``fp32`` leaves the results bit-identical to a learner built without the argument.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn

from byot_ray.config import ConfigError, DistillConfig, MinAtarSettings, load_config
from byot_ray.envs import make_vec_env
from byot_ray.learning.distill import GameData, PolicyDistiller
from byot_ray.learning.models import build_model, learner_autocast
from byot_ray.learning.multitask import GameRollout, MultiTaskPPOLearner
from byot_ray.learning.ppo import compute_gae

ROOT = Path(__file__).resolve().parent.parent


class DtypeLog:
    """Records the output dtype of every Linear / Conv2d call, by phase."""

    def __init__(self, model: nn.Module):
        self.phase, self.seen = "idle", {}
        for m in model.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                m.register_forward_hook(self._hook)

    def _hook(self, _module, _inputs, out):
        self.seen.setdefault(self.phase, set()).add(out.dtype)


def _float32_state(model: nn.Module, optimizer: torch.optim.Optimizer) -> None:
    assert {p.dtype for p in model.parameters()} == {torch.float32}
    assert {p.grad.dtype for p in model.parameters() if p.grad is not None} == {torch.float32}
    assert {v.dtype for s in optimizer.state.values() for k, v in s.items() if k != "step"} == {torch.float32}


def test_bf16_ppo_update_runs_the_learner_in_bf16_and_acting_in_fp32(tiny_finetuner):
    tuner = tiny_finetuner(precision="bf16")
    log = DtypeLog(tuner.model)
    log.phase = "rollout"
    rollout = tuner.collect_rollout()
    log.phase = "update"
    stats = tuner.update(rollout)
    log.phase = "relabel"
    logits, values = tuner.teacher_outputs(rollout.obs.flatten(0, 1))
    assert log.seen == {"rollout": {torch.float32}, "update": {torch.bfloat16}, "relabel": {torch.float32}}
    assert logits.dtype == values.dtype == torch.float32
    assert all(np.isfinite(v) for v in stats.values())
    _float32_state(tuner.model, tuner.optimizer)


def test_fp32_is_bit_identical_to_the_default_and_bf16_is_reproducible(tiny_finetuner):
    def trained(precision):
        tuner = tiny_finetuner(**({} if precision is None else {"precision": precision}))
        tuner.run()
        return [p.detach().clone() for p in tuner.model.parameters()]

    default, fp32, bf16_a, bf16_b = trained(None), trained("fp32"), trained("bf16"), trained("bf16")
    assert all(torch.equal(a, b) for a, b in zip(default, fp32))
    assert all(torch.equal(a, b) for a, b in zip(bf16_a, bf16_b))  # same seed, same bits
    assert not all(torch.equal(a, b) for a, b in zip(fp32, bf16_a))  # it did change the arithmetic


def test_bf16_multitask_update_and_distillation_steps_are_bf16_their_measures_fp32(tiny_finetuner):
    tuner = tiny_finetuner(precision="fp32")
    r = tuner.collect_rollout()
    adv, ret = compute_gae(r.rewards, r.values, r.last_value, r.terminated, r.truncated, 0.99, 0.95)
    rollouts = [GameRollout(g, r.obs.flatten(0, 1), r.actions.flatten(), r.logprobs.flatten(),
                            r.values.flatten(), adv.flatten(), ret.flatten(), r.valid.flatten()) for g in (0, 1)]
    for method in ("sum", "pcgrad"):
        learner = MultiTaskPPOLearner(build_model("minatar_cnn", (10, 10, 10), 6), tuner.ppo, tuner.cfg, method,
                                      precision="bf16")
        log = DtypeLog(learner.model)
        log.phase = "update"
        learner.update(rollouts)
        assert log.seen == {"update": {torch.bfloat16}}, method
        _float32_state(learner.model, learner.optimizer)

    obs = r.obs.flatten(0, 1)
    data = [GameData("breakout", 0, obs, torch.randn(len(obs), 6), torch.randn(len(obs)))]
    distiller = PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6), DistillConfig(steps=8, minibatches=4),
                                seed=0, precision="bf16")
    log = DtypeLog(distiller.model)
    log.phase = "distill"
    out = distiller.distill(data)
    assert log.seen == {"distill": {torch.bfloat16, torch.float32}}  # steps bf16, the KL before/after fp32
    log.seen.clear()
    distiller.measure(data)
    assert log.seen == {"distill": {torch.float32}}
    assert out["steps"] == 8 and np.all(np.isfinite(out["kl"]))
    _float32_state(distiller.model, distiller.optimizer)


@pytest.mark.slow
def test_a_bf16_student_learns_its_teacher_as_an_fp32_one_does(all_cores):
    """The distillation known answer of test_distill, under bf16: the KL falls tenfold, in
    half its steps (150: ~70x here; bf16 matmuls on a CPU without bf16 units are ~15x
    slower than fp32)."""
    torch.manual_seed(0)
    teacher = build_model("minatar_cnn", (10, 10, 10), 6)
    with torch.no_grad():
        for m in teacher.modules():
            if isinstance(m, nn.Linear) and m.out_features == 6:
                nn.init.normal_(m.weight, std=1.0)
    env = make_vec_env("breakout", 8, MinAtarSettings(), seed=0)
    obs = []
    o = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(128):
        obs.append(torch.from_numpy(o.copy()))
        o, *_ = env.step(rng.integers(0, env.spec.num_actions, env.num_envs))
    obs = torch.cat(obs)
    with torch.no_grad():
        logits, values = teacher(obs)
    data = [GameData("breakout", 0, obs, logits, values)]
    out = PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6), DistillConfig(steps=150, minibatches=8, lr=1e-3),
                          seed=0, precision="bf16").distill(data)
    assert out["kl_before"][0] > 0.05 and out["kl"][0] <= 0.1 * out["kl_before"][0], (out["kl_before"], out["kl"])


def test_precision_is_validated_by_name():
    with pytest.raises(ConfigError, match=r"model\.precision: expected one of 'fp32', 'bf16', got 'fp16'"):
        load_config(ROOT / "configs/smoke.yaml", ["model.precision=fp16"])
    with pytest.raises(ValueError, match=r"model\.precision: expected one of fp32, bf16, got 'half'"):
        learner_autocast("half", "cpu")
    assert load_config(ROOT / "configs/smoke.yaml").model.precision == "fp32"


def test_the_run_config_reaches_every_learner():
    """``model.precision`` of the run's config is what the teacher, the distiller and the
    multi-task learner use (the actors' classes, built as Ray builds them)."""
    from byot_ray.config import to_dict
    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.runtime.distiller import Distiller
    from byot_ray.runtime.learner import MultiGameLearner
    from byot_ray.runtime.teacher import Teacher

    cfg = load_config(ROOT / "configs/smoke.yaml", ["model.precision=bf16", "games=[breakout, asterix]"])
    shape = ModelShape.for_games(cfg, cfg.games)
    teacher = Teacher("breakout", 0, to_dict(cfg), shape, 0)
    assert teacher.finetuner.precision == "bf16"
    assert Distiller(to_dict(cfg), shape, 0, device="cpu").core.precision == "bf16"
    assert MultiGameLearner(to_dict(cfg), shape, 0, method="pcgrad").core.precision == "bf16"
