"""PPO pieces against hand-computed values, and the fine-tuner on a real MinAtar game."""

import math

import numpy as np
import pytest
import torch

from byot_ray.config import FinetuneConfig, MinAtarSettings, PPOConfig
from byot_ray.envs import make_vec_env
from byot_ray.learning.models import build_model
from byot_ray.learning.ppo import PPOFineTuner, compute_gae, ppo_loss


def _gae(term=(0, 0, 0), trunc=(0, 0, 0)):
    r = torch.tensor([[1.0], [2.0], [3.0]])
    v = torch.tensor([[0.5], [1.0], [1.5]])
    return compute_gae(r, v, torch.tensor([2.0]), torch.tensor(term).bool()[:, None],
                       torch.tensor(trunc).bool()[:, None], gamma=0.9, gae_lambda=0.8)


def test_gae_without_dones_matches_hand_computation():
    adv, ret = _gae()
    # deltas: 1 + .9*1 - .5 = 1.4 ; 2 + .9*1.5 - 1 = 2.35 ; 3 + .9*2 - 1.5 = 3.3
    expected = [1.4 + 0.72 * (2.35 + 0.72 * 3.3), 2.35 + 0.72 * 3.3, 3.3]
    assert adv[:, 0].tolist() == pytest.approx(expected)
    assert ret[:, 0].tolist() == pytest.approx([e + v for e, v in zip(expected, [0.5, 1.0, 1.5])])


def test_gae_termination_does_not_bootstrap_and_cuts_the_trace():
    adv, _ = _gae(term=(0, 1, 0))
    # t1 terminal: delta = 2 - 1 = 1.0, no trace from t2; t0 = 1.4 + .72 * 1.0
    assert adv[:, 0].tolist() == pytest.approx([1.4 + 0.72 * 1.0, 1.0, 3.3])


def test_gae_truncation_bootstraps_from_the_final_observation():
    adv, _ = _gae(trunc=(0, 1, 0))
    # t1 truncated: the next obs is the final obs, so delta = 2 + .9*1.5 - 1 = 2.35, trace cut
    assert adv[:, 0].tolist() == pytest.approx([1.4 + 0.72 * 2.35, 2.35, 3.3])


def test_ppo_loss_hand_computed_and_masked():
    cfg = PPOConfig(clip=0.2, vf_coef=0.5, ent_coef=0.01, norm_adv=False)
    logits = torch.tensor([[0.0, 0.0], [0.0, 0.0]], requires_grad=True)
    values = torch.tensor([1.0, 5.0])
    actions = torch.tensor([0, 1])
    old_logp = torch.log(torch.tensor([0.5, 0.5]))
    adv = torch.tensor([2.0, -100.0])
    returns = torch.tensor([3.0, 0.0])
    mask = torch.tensor([True, False])  # the second sample is a reset step
    loss, info = ppo_loss(logits, values, actions, old_logp, values, adv, returns, mask, cfg)
    # ratio 1: pg = -2 ; v = .5*(1-3)^2 = 2 ; entropy = ln 2
    assert info["pg_loss"] == pytest.approx(-2.0)
    assert info["v_loss"] == pytest.approx(2.0)
    assert info["entropy"] == pytest.approx(math.log(2))
    assert loss.item() == pytest.approx(-2.0 + 0.5 * 2.0 - 0.01 * math.log(2))


def test_ppo_loss_clips_the_ratio():
    cfg = PPOConfig(clip=0.1, vf_coef=0.0, ent_coef=0.0, norm_adv=False)
    # new prob of action 0 = sigmoid(2) ~ 0.881, old 0.5: ratio 1.76 > 1.1, positive advantage -> clipped
    logits = torch.tensor([[2.0, 0.0]], requires_grad=True)
    loss, info = ppo_loss(logits, torch.zeros(1), torch.tensor([0]), torch.log(torch.tensor([0.5])),
                          torch.zeros(1), torch.tensor([1.0]), torch.zeros(1), torch.ones(1, dtype=torch.bool), cfg)
    assert info["pg_loss"] == pytest.approx(-1.1)
    assert info["clipfrac"] == 1.0
    loss.backward()
    assert torch.all(logits.grad == 0)  # clipped: no gradient through the ratio


def _finetuner(num_envs=8, horizon=16, updates=2, buffer_rollouts=1, game="breakout", seed=0,
               keep_optimizer_state=False):
    env = make_vec_env(game, num_envs, MinAtarSettings(), seed=seed)
    model = build_model("minatar_cnn", env.spec.obs_shape, env.spec.num_actions)
    ppo = PPOConfig(horizon=horizon, minibatches=4)
    ft = FinetuneConfig(updates=updates, buffer_rollouts=buffer_rollouts, lr=2.5e-4,
                        keep_optimizer_state=keep_optimizer_state)
    return PPOFineTuner(model, env, ppo, ft, game, 0, seed=seed)


def test_final_batch_holds_the_final_teachers_outputs():
    tuner = _finetuner(updates=3, buffer_rollouts=2)
    result = tuner.run()
    fb = result.final_batch
    assert fb.obs.shape == (32, 8, 10, 10, 10) and fb.obs.dtype == np.uint8
    assert fb.logits.shape == (32, 8, 6) and fb.values.shape == (32, 8)
    assert result.metrics["env_steps"] == 3 * 16 * 8
    with torch.no_grad():
        logits, values = tuner.model(torch.from_numpy(fb.obs.reshape(-1, 10, 10, 10)))
    np.testing.assert_allclose(fb.logits.reshape(-1, 6), logits.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(fb.values.reshape(-1), values.numpy(), rtol=1e-5, atol=1e-6)


def test_spawn_copies_the_student_and_resets_adam():
    tuner = _finetuner()
    student = build_model("minatar_cnn", (10, 10, 10), 6).state_dict()
    tuner.run()
    assert tuner.optimizer.state  # Adam moments exist after training
    tuner.load_student(student)
    for k, v in tuner.model.state_dict().items():
        assert torch.equal(v, student[k])
    assert not tuner.optimizer.state  # fresh Adam at every spawn (paper default)


def test_spawn_keeps_adam_when_asked():
    tuner = _finetuner(keep_optimizer_state=True)
    student = build_model("minatar_cnn", (10, 10, 10), 6).state_dict()
    tuner.run()
    moments = [v["exp_avg"].clone() for v in tuner.optimizer.state.values()]
    steps = [float(v["step"]) for v in tuner.optimizer.state.values()]
    tuner.load_student(student)
    for k, v in tuner.model.state_dict().items():
        assert torch.equal(v, student[k])
    kept = list(tuner.optimizer.state.values())
    assert [float(v["step"]) for v in kept] == steps  # the same moments, bound to the same tensors
    assert all(torch.equal(v["exp_avg"], moments[i]) for i, v in enumerate(kept))
    tuner.run()  # and training goes on from them
    assert all(float(v["step"]) > s for v, s in zip(tuner.optimizer.state.values(), steps))


def test_offline_collection_does_not_update():
    tuner = _finetuner()
    before = {k: v.clone() for k, v in tuner.model.state_dict().items()}
    result = tuner.run(train=False)
    assert result.final_batch.obs.shape[0] == 16
    for k, v in tuner.model.state_dict().items():
        assert torch.equal(v, before[k])


def test_target_kl_stops_the_epochs_of_every_ppo_learner():
    """A tiny ppo.target_kl stops after the first epoch: minibatches Adam steps, not
    epochs x minibatches, in the single-game fine-tuner and in the multi-game learner."""
    from dataclasses import replace

    from byot_ray.learning.multitask import GameRollout, MultiTaskPPOLearner
    from byot_ray.learning.ppo import compute_gae

    for target_kl, epochs_run in ((None, 4), (1e-12, 1)):
        tuner = _finetuner(updates=1)
        tuner.ppo = replace(tuner.ppo, target_kl=target_kl)
        tuner.run()
        assert {float(v["step"]) for v in tuner.optimizer.state.values()} == {epochs_run * tuner.ppo.minibatches}

        r = tuner.collect_rollout()
        adv, ret = compute_gae(r.rewards, r.values, r.last_value, r.terminated, r.truncated, 0.99, 0.95)
        rollouts = [GameRollout(g, r.obs.flatten(0, 1), r.actions.flatten(), r.logprobs.flatten(),
                                r.values.flatten(), adv.flatten(), ret.flatten(), r.valid.flatten())
                    for g in (0, 1)]
        learner = MultiTaskPPOLearner(build_model("minatar_cnn", (10, 10, 10), 6), tuner.ppo, tuner.cfg, "sum")
        learner.update(rollouts)
        assert {float(v["step"]) for v in learner.optimizer.state.values()} == {epochs_run * tuner.ppo.minibatches}
