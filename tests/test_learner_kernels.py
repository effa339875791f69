"""``model.fused_adam`` and ``model.compile``: faster kernels for the learners, same rule.

Known answers: one fused Adam step is Adam's rule computed by hand (to float32 rounding)
and matches the default implementation to 1e-6; each option off leaves the learners
bit-identical to ones built without it; on, a run is reproducible per seed and close to
the default; ``compile`` wraps only what the updates call (the eager network, shared,
still acts, relabels and is checkpointed); the run's config reaches the teacher (also
after a spawn's fresh Adam), the distiller and the multi-task learner; the fused
optimiser's state survives a checkpoint round trip (``weights_only=True``).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from byot_ray.config import ConfigError, load_config, to_dict
from byot_ray.learning.models import make_adam

ROOT = Path(__file__).resolve().parent.parent


def _fused(opt: torch.optim.Optimizer) -> bool:
    return bool(opt.param_groups[0].get("fused"))


def _compiled_over(learner: torch.nn.Module, model: torch.nn.Module) -> bool:
    """True: ``learner`` is a torch.compile wrapper of ``model``; False: it is ``model``."""
    if learner is model:
        return False
    assert getattr(learner, "_orig_mod", None) is model, type(learner)
    return True


def test_one_fused_step_is_adams_rule():
    lr, eps, b1, b2 = 1e-2, 1e-5, 0.9, 0.999
    w0 = torch.tensor([0.5, -1.0, 2.0])
    grads = [torch.tensor([0.1, -0.2, 0.3]), torch.tensor([-0.4, 0.5, 0.05])]
    for fused in (False, True):
        w = torch.nn.Parameter(w0.clone())
        opt = make_adam([w], lr, eps, fused=fused)
        assert _fused(opt) == fused
        m = v = torch.zeros(3, dtype=torch.float64)
        expected = w0.double()
        for t, g in enumerate(grads, start=1):
            w.grad = g.clone()
            opt.step()
            m = b1 * m + (1 - b1) * g.double()
            v = b2 * v + (1 - b2) * g.double() ** 2
            step = lr / (1 - b1 ** t) * m / ((v / (1 - b2 ** t)).sqrt() + eps)
            expected = expected - step
        assert torch.allclose(w.detach().double(), expected, atol=1e-6, rtol=0), (fused, w, expected)


def test_off_is_bit_identical_to_the_default_and_on_is_reproducible(tiny_finetuner):
    def trained(fused_adam):
        tuner = tiny_finetuner(**({} if fused_adam is None else {"fused_adam": fused_adam}))
        tuner.run()
        return [p.detach().clone() for p in tuner.model.parameters()]

    default, off, on_a, on_b = trained(None), trained(False), trained(True), trained(True)
    assert all(torch.equal(a, b) for a, b in zip(default, off))
    assert all(torch.equal(a, b) for a, b in zip(on_a, on_b))  # same seed, same bits
    # the same rule: after 2 PPO updates (16 Adam steps) the weights agree closely
    assert max(float((a - b).abs().max()) for a, b in zip(off, on_a)) < 1e-3


def test_the_run_config_reaches_every_learner_and_the_state_round_trips(tiny_finetuner):
    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.runtime.distiller import Distiller
    from byot_ray.runtime.learner import MultiGameLearner
    from byot_ray.runtime.teacher import Teacher

    for flag in (False, True):
        on = str(flag).lower()
        cfg = load_config(ROOT / "configs/smoke.yaml", [f"model.fused_adam={on}", f"model.compile={on}",
                                                        "games=[breakout, asterix]"])
        shape = ModelShape.for_games(cfg, cfg.games)
        teacher = Teacher("breakout", 0, to_dict(cfg), shape, 0)
        assert _fused(teacher.finetuner.optimizer) == flag
        teacher.finetuner.load_student(teacher.finetuner.model.state_dict())  # a spawn: a fresh Adam
        assert _fused(teacher.finetuner.optimizer) == flag
        distiller = Distiller(to_dict(cfg), shape, 0, device="cpu")
        assert _fused(distiller.core.optimizer) == flag
        learner = MultiGameLearner(to_dict(cfg), shape, 0, method="pcgrad")
        assert _fused(learner.core.optimizer) == flag
        for core, model in ((teacher.finetuner, teacher.finetuner.model), (distiller.core, distiller.model),
                            (learner.core, learner.model)):
            assert _compiled_over(core.learner, model) == flag

    # a fused optimiser with state saves and loads as checkpoints do (weights_only=True)
    tuner = tiny_finetuner(fused_adam=True)
    tuner.run()
    buf = io.BytesIO()
    torch.save(tuner.optimizer.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    fresh = make_adam(tuner.model.parameters(), tuner.cfg.lr, tuner.cfg.adam_eps, fused=True)
    fresh.load_state_dict(state)
    for a, b in zip(tuner.optimizer.state.values(), fresh.state.values()):
        assert all(torch.equal(a[k], b[k]) for k in ("exp_avg", "exp_avg_sq"))
        assert math.isclose(float(a["step"]), float(b["step"]))


@pytest.mark.subprocess
def test_compile_wraps_only_the_updates_and_is_reproducible(tiny_finetuner):
    def trained(compile):
        tuner = tiny_finetuner(**({} if compile is None else {"compile": compile}))
        assert _compiled_over(tuner.learner, tuner.model) == bool(compile)
        stats = tuner.run().metrics
        assert all(np.isfinite(v) for v in stats.values())
        return [p.detach().clone() for p in tuner.model.parameters()]

    default, off, on_a, on_b = trained(None), trained(False), trained(True), trained(True)
    assert all(torch.equal(a, b) for a, b in zip(default, off))
    assert all(torch.equal(a, b) for a, b in zip(on_a, on_b))  # same seed, same bits
    assert max(float((a - b).abs().max()) for a, b in zip(off, on_a)) < 1e-3


def test_options_are_validated_by_name():
    for key in ("fused_adam", "compile"):
        with pytest.raises(ConfigError, match=rf"model\.{key}: expected true/false, got 'maybe'"):
            load_config(ROOT / "configs/smoke.yaml", [f"model.{key}=maybe"])
        assert getattr(load_config(ROOT / "configs/smoke.yaml").model, key) is False
