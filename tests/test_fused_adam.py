"""``model.fused_adam``: the learners' Adam as torch's fused kernel.

Known answers: one fused step is Adam's rule computed by hand (to float32 rounding) and
matches the default implementation to 1e-6; off, the learners are bit-identical to ones
built without the argument; on, a run is reproducible per seed; the run's config reaches
the teacher (also after a spawn's fresh Adam), the distiller and the multi-task learner;
the fused optimiser's state survives a checkpoint round trip (``weights_only=True``).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest
import torch

from byot_ray.config import ConfigError, load_config, to_dict
from byot_ray.models import make_adam

ROOT = Path(__file__).resolve().parent.parent


def _fused(opt: torch.optim.Optimizer) -> bool:
    return bool(opt.param_groups[0].get("fused"))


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
    from byot_ray.runtime.common import ModelShape
    from byot_ray.runtime.distiller import Distiller
    from byot_ray.runtime.learner import MultiGameLearner
    from byot_ray.runtime.teacher import Teacher

    for flag in (False, True):
        cfg = load_config(ROOT / "configs/smoke.yaml", [f"model.fused_adam={str(flag).lower()}",
                                                        "games=[breakout, asterix]"])
        shape = ModelShape.for_games(cfg, cfg.games)
        teacher = Teacher("breakout", 0, to_dict(cfg), shape, 0)
        assert _fused(teacher.finetuner.optimizer) == flag
        teacher.finetuner.load_student(teacher.finetuner.model.state_dict())  # a spawn: a fresh Adam
        assert _fused(teacher.finetuner.optimizer) == flag
        distiller = Distiller(to_dict(cfg), shape, 0, device="cpu")
        assert _fused(distiller.core.optimizer) == flag
        assert _fused(MultiGameLearner(to_dict(cfg), shape, 0, method="pcgrad").core.optimizer) == flag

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


def test_fused_adam_is_validated_by_name():
    with pytest.raises(ConfigError, match=r"model\.fused_adam: expected true/false, got 'maybe'"):
        load_config(ROOT / "configs/smoke.yaml", ["model.fused_adam=maybe"])
    assert load_config(ROOT / "configs/smoke.yaml").model.fused_adam is False
