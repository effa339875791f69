"""Distillation loss against hand values; distilling a fixed teacher into a fresh student."""

import copy
import math

import numpy as np
import pytest
import torch

from byot_ray.config import DistillConfig, MinAtarSettings
from byot_ray.envs import make_vec_env
from byot_ray.learning.distill import BalancedMinibatches, GameData, PolicyDistiller, distill_loss, kl_teacher_student
from byot_ray.learning.models import build_model


def test_kl_matches_hand_computation():
    teacher = torch.tensor([[0.0, 0.0]])  # [0.5, 0.5]
    student = torch.log(torch.tensor([[0.25, 0.75]]))
    expected = 0.5 * math.log(0.5 / 0.25) + 0.5 * math.log(0.5 / 0.75)
    assert kl_teacher_student(teacher, student).item() == pytest.approx(expected, rel=1e-6)


def test_temperature_sharpens_the_target_and_one_is_the_paper_loss_bit_for_bit():
    teacher = torch.tensor([[math.log(3.0), 0.0]])  # [0.75, 0.25]
    student = torch.log(torch.tensor([[0.5, 0.5]]))
    # tau = 0.5: softmax(2 z) = [9, 1] / 10
    expected = 0.9 * math.log(0.9 / 0.5) + 0.1 * math.log(0.1 / 0.5)
    assert kl_teacher_student(teacher, student, 0.5).item() == pytest.approx(expected, rel=1e-6)
    t, s = torch.randn(32, 6), torch.randn(32, 6)
    assert torch.equal(kl_teacher_student(t, s, 1.0), kl_teacher_student(t, s))
    sharp = kl_teacher_student(t, t, 0.25)  # the student at tau = 1 is no longer the target
    assert torch.all(sharp >= 0) and sharp.mean() > 0.05


def test_measure_reports_how_often_the_greedy_actions_agree():
    obs = _real_states("breakout", 64, 0)
    student = build_model("minatar_cnn", (10, 10, 10), 6)
    with torch.no_grad():
        logits, values = student(obs)
    target = logits.clone()
    top = logits.argmax(-1)
    flipped = torch.arange(64) < 16  # a quarter of the states: the teacher's greedy action moved
    target[flipped, top[flipped]] -= 100.0
    d = PolicyDistiller(student, DistillConfig(steps=1, minibatches=1), seed=0)
    kl, _, agree = d.measure([GameData("breakout", 0, obs, target, values)])
    assert agree.tolist() == [0.75]
    _, _, agree = d.measure([GameData("breakout", 0, obs, logits, values)])
    assert agree.tolist() == [1.0]


def test_a_sharper_target_keeps_more_of_the_teachers_greedy_actions():
    """Near-tie teacher policies: at the same budget, tau < 1 leaves the student's argmax on
    the teacher's more often than tau = 1 (the greedy-evaluation gap of docs/reading.md)."""
    torch.manual_seed(0)
    obs = _real_states("breakout", 512, 0)
    teacher = build_model("minatar_cnn", (10, 10, 10), 6)
    with torch.no_grad():
        logits, values = teacher(obs)
    logits = logits * 0.2  # close to uniform: the top two actions are near-ties
    data = [GameData("breakout", 0, obs, logits, values)]
    agree = {}
    for tau in (1.0, 0.1):
        torch.manual_seed(1)
        d = PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6),
                            DistillConfig(steps=60, minibatches=4, lr=1e-3, temperature=tau), seed=0)
        out = d.distill(data)
        agree[tau] = float(out["agree"][0])
        assert out["agree_before"][0] < 0.5
    assert agree[0.1] > agree[1.0] + 0.1, agree


def test_loss_is_zero_when_student_equals_teacher():
    logits = torch.randn(6, 18)
    values = torch.randn(6)
    loss, kl, v = distill_loss(logits, values, logits.clone(), values.clone(),
                               torch.tensor([0, 0, 1, 1, 2, 2]), 3)
    assert loss.item() == pytest.approx(0.0, abs=1e-6)
    assert torch.allclose(kl, torch.zeros(3), atol=1e-6)


def test_no_gradient_reaches_the_teacher():
    t_logits = torch.randn(4, 6, requires_grad=True)
    t_values = torch.randn(4, requires_grad=True)
    s_logits = torch.randn(4, 6, requires_grad=True)
    s_values = torch.randn(4, requires_grad=True)
    loss, _, _ = distill_loss(s_logits, s_values, t_logits, t_values, torch.tensor([0, 0, 1, 1]), 2)
    loss.backward()
    assert t_logits.grad is None and t_values.grad is None
    assert s_logits.grad is not None and s_values.grad is not None


def test_each_game_weighs_the_same_whatever_its_sample_count():
    s_logits = torch.zeros(4, 2)
    t_logits = torch.zeros(4, 2)
    s_values = torch.tensor([0.0, 0.0, 0.0, 0.0])
    t_values = torch.tensor([2.0, 1.0, 1.0, 1.0])  # game 0: one sample err 4; game 1: three err 1
    loss, _, v = distill_loss(s_logits, s_values, t_logits, t_values, torch.tensor([0, 1, 1, 1]), 2)
    assert v.tolist() == pytest.approx([4.0, 1.0])
    assert loss.item() == pytest.approx((4.0 + 1.0) / 2)  # not (4 + 3) / 4


def test_balanced_minibatches_hold_every_game_equally():
    data = [GameData(f"g{i}", i, torch.zeros(n, 1, 1, 1, dtype=torch.uint8), torch.zeros(n, 2), torch.zeros(n))
            for i, n in enumerate([64, 128])]
    batches = BalancedMinibatches(data, minibatches=8, generator=torch.Generator().manual_seed(0))
    seen = [set(), set()]
    for _ in range(8):  # one pass covers every sample once
        idx, _ = next(batches)
        assert [len(i) for i in idx] == [8, 16]
        for s, i in zip(seen, idx):
            s.update(i.tolist())
    assert [len(s) for s in seen] == [64, 128]


def _real_states(game, n, seed):
    env = make_vec_env(game, 16, MinAtarSettings(), seed=seed)
    obs, out = env.reset(), []
    rng = np.random.default_rng(seed)
    while sum(len(o) for o in out) < n:
        obs, *_ = env.step(rng.integers(0, 6, 16))
        out.append(obs)
    return torch.from_numpy(np.concatenate(out)[:n])


@pytest.mark.slow
def test_distilling_a_fixed_teacher_cuts_the_kl_by_90_percent():
    torch.manual_seed(0)
    games = ["breakout", "space_invaders"]
    teacher = build_model("minatar_cnn", (10, 10, 10), 6)
    with torch.no_grad():  # a peaked, state-dependent teacher policy: a large-gain policy head
        heads = [m for m in teacher.modules() if isinstance(m, torch.nn.Linear) and m.out_features == 6]
        assert heads
        for m in heads:
            torch.nn.init.normal_(m.weight, std=1.0)
    data = []
    for g, game in enumerate(games):
        obs = _real_states(game, 1024, seed=g)
        with torch.no_grad():
            logits, values = teacher(obs)
        data.append(GameData(game, g, obs, logits, values))
    student = build_model("minatar_cnn", (10, 10, 10), 6)
    distiller = PolicyDistiller(student, DistillConfig(steps=300, minibatches=8, lr=1e-3), seed=0)
    out = distiller.distill(data)
    assert np.all(out["kl_before"] > 0.05)
    assert np.all(out["kl"] <= 0.1 * out["kl_before"]), (out["kl_before"], out["kl"])


def test_student_optimizer_state_is_kept_across_calls():
    data = [GameData("breakout", 0, _real_states("breakout", 64, 0), torch.randn(64, 6), torch.randn(64))]
    distiller = PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6),
                                DistillConfig(steps=3, minibatches=4), seed=0)
    distiller.distill(data)
    step_after_first = next(iter(distiller.optimizer.state.values()))["step"].item()
    distiller.distill(data)
    assert next(iter(distiller.optimizer.state.values()))["step"].item() == step_after_first + 3


def _steps_taken(distiller):
    return int(next(iter(distiller.optimizer.state.values()))["step"].item())


def test_n_d_read_as_steps_or_as_passes_over_the_minibatches():
    data = [GameData("breakout", 0, _real_states("breakout", 64, 0), torch.randn(64, 6), torch.randn(64))]
    as_steps = PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6),
                               DistillConfig(steps=5, minibatches=4), seed=0)
    assert as_steps.distill(data)["steps"] == 5 and _steps_taken(as_steps) == 5
    as_passes = PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6),
                                DistillConfig(steps=None, epochs=3, minibatches=4), seed=0)
    out = as_passes.distill(data)
    assert out["steps"] == 12 and not out["stopped_early"] and _steps_taken(as_passes) == 12


def test_stop_kl_ends_at_the_first_pass_below_the_threshold():
    torch.manual_seed(0)
    obs = _real_states("breakout", 64, 0)
    student = build_model("minatar_cnn", (10, 10, 10), 6)
    with torch.no_grad():
        logits, values = copy.deepcopy(student)(obs)
    data = [GameData("breakout", 0, obs, logits, values)]  # the teacher is the student: KL 0
    d = PolicyDistiller(student, DistillConfig(steps=400, minibatches=4, stop_kl=1e-3), seed=0)
    out = d.distill(data)
    assert out["steps"] == 4 and out["stopped_early"] and out["kl"].max() < 1e-3  # one pass of 4
    far = [GameData("breakout", 0, obs, torch.randn(64, 6) * 5, values)]  # cannot get below 1e-9
    d = PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6),
                        DistillConfig(steps=10, minibatches=4, stop_kl=1e-9), seed=0)
    out = d.distill(far)
    assert out["steps"] == 10 and not out["stopped_early"]  # the step cap holds


def test_distill_budget_config_is_one_reading_at_a_time():
    from byot_ray.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="^distill.steps / distill.epochs: set exactly one"):
        load_config("configs/smoke.yaml", ["distill.epochs=2"])
    with pytest.raises(ConfigError, match=r"^distill.epochs: expected null \(N_D read as steps\) or a value in \[1, 100000\]"):
        load_config("configs/smoke.yaml", ["distill.steps=null", "distill.epochs=0"])
    with pytest.raises(ConfigError, match="^distill.stop_kl: algo=centroid does not distill"):
        load_config("configs/smoke.yaml", ["algo=centroid", "distill.stop_kl=0.01"])
    assert load_config("configs/smoke.yaml", ["distill.steps=null", "distill.epochs=2"]).distill.epochs == 2


def test_annealed_lr_known_answer():
    """distill.anneal_lr: linear from lr at the first iteration towards 0 (CleanRL's anneal_lr)."""
    from byot_ray.learning.distill import annealed_lr

    lr = 2.0 ** -11  # ~4.9e-4, and every product below exact in binary
    assert [annealed_lr(lr, done, 4096) for done in (0, 1024, 2048, 3072)] == [lr, 0.75 * lr, 0.5 * lr, 0.25 * lr]
    assert annealed_lr(lr, 4096, 4096) == 0.0 and annealed_lr(lr, 5000, 4096) == 0.0


def test_a_distill_call_at_another_lr_is_a_distiller_built_with_it():
    """The lr a call names is the one its steps take: bit-identical to a distiller built
    with that lr; without one the optimizer's stays."""
    data = [GameData("breakout", 0, _real_states("breakout", 64, 0), torch.randn(64, 6), torch.randn(64))]

    def distiller(lr):
        torch.manual_seed(0)
        return PolicyDistiller(build_model("minatar_cnn", (10, 10, 10), 6), DistillConfig(steps=3, minibatches=4, lr=lr),
                               seed=0)

    built, told = distiller(2e-4), distiller(5e-4)
    assert built.distill(data)["lr"] == 2e-4
    assert told.distill(data, lr=2e-4)["lr"] == 2e-4
    a, b = built.model.state_dict(), told.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    other = distiller(5e-4)
    assert other.distill(data)["lr"] == 5e-4
    c = other.model.state_dict()
    assert not all(torch.equal(a[k], c[k]) for k in a)  # the lr is what made them equal
    assert told.distill(data)["lr"] == 2e-4  # without one, the last one named stays
