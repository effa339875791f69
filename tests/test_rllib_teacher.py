"""An expert trained by RLlib's PPO on our env settings and network, used as a teacher
through its RLModule (``byot_ray.rllib``)."""

import numpy as np
import pytest
import torch
from conftest import starts_ray

from byot_ray.config import load_config
from byot_ray.envs import make_vec_env, settings_for
from byot_ray.learning.checkpoint import CheckpointError
from byot_ray.rllib.expert import ByotGymEnv, rllib_ppo_config, train_rllib_expert
from byot_ray.rllib.teacher import RLlibTeacher
from byot_ray.runtime.planner import PlacementError

GAME = "breakout"
# 4 envs x 32 steps per RLlib iteration, 2 epochs of 4 minibatches; one local Ray CPU
OVERRIDES = ["envs.num_envs=4", "ppo.horizon=32", "ppo.epochs=2", "runtime.num_cpus=1"]


@pytest.fixture(scope="module")
def rllib_cfg():
    return load_config("configs/smoke.yaml", OVERRIDES)


@pytest.fixture(scope="module")
@starts_ray
def rllib_expert_checkpoint(rllib_cfg, tmp_path_factory):
    """The RLModule checkpoint of a tiny RLlib PPO expert on breakout (3 iterations)."""
    return train_rllib_expert(GAME, rllib_cfg, 3, str(tmp_path_factory.mktemp("rllib_expert")))


@pytest.fixture(scope="module")
@starts_ray
def rllib_initial_checkpoint(rllib_cfg, tmp_path_factory):
    """The same run before training (RLlib seeds the module's init from debugging(seed))."""
    return train_rllib_expert(GAME, rllib_cfg, 0, str(tmp_path_factory.mktemp("rllib_initial")))


def _obs(cfg, n=16):
    env = make_vec_env(GAME, n, settings_for(cfg, GAME, train=True), seed=123)
    obs = [env.reset()] + [env.step(np.random.default_rng(i).integers(0, 6, n))[0] for i in range(5)]
    return torch.from_numpy(np.concatenate(obs))


def test_teacher_outputs(rllib_cfg, rllib_expert_checkpoint):
    teacher = RLlibTeacher.from_checkpoint(rllib_expert_checkpoint).eval()
    assert teacher.obs_shape == (10, 10, 10) and teacher.num_actions == 6
    obs = _obs(rllib_cfg)
    assert obs.dtype == torch.uint8
    with torch.no_grad():
        logits, values = teacher(obs)
        module = teacher.module
        own = module.forward_inference({"obs": obs})["action_dist_inputs"]
        own_values = module.compute_values({"obs": obs})
        net_logits, net_values = module.net(obs)  # exactly our network inside
    assert logits.shape == (len(obs), 6) and logits.dtype == torch.float32
    assert values.shape == (len(obs),) and values.dtype == torch.float32
    torch.testing.assert_close(logits, own)
    torch.testing.assert_close(values, own_values)
    torch.testing.assert_close(logits, net_logits)
    torch.testing.assert_close(values, net_values)


def test_training_changed_the_weights(rllib_expert_checkpoint, rllib_initial_checkpoint):
    trained = RLlibTeacher.from_checkpoint(rllib_expert_checkpoint).state_dict()
    initial = RLlibTeacher.from_checkpoint(rllib_initial_checkpoint).state_dict()
    assert trained.keys() == initial.keys()
    changed = [k for k in trained if not torch.equal(trained[k], initial[k])]
    assert len(changed) == len(trained), f"unchanged by training: {sorted(set(trained) - set(changed))}"


def test_bad_checkpoint_paths(tmp_path, rllib_expert_checkpoint):
    with pytest.raises(CheckpointError, match=f"^{tmp_path}: not an RLModule checkpoint"):
        RLlibTeacher.from_checkpoint(tmp_path)
    algo_dir = rllib_expert_checkpoint.split("/learner_group/")[0]  # the whole algorithm's checkpoint
    with pytest.raises(CheckpointError, match="not an RLModule checkpoint; its RLModule is "):
        RLlibTeacher.from_checkpoint(algo_dir)


def test_refuses_a_module_without_values():
    import gymnasium as gym
    from ray.rllib.core.rl_module.torch import TorchRLModule

    class PolicyOnly(TorchRLModule):
        def setup(self):
            self.pi = torch.nn.Linear(4, 3)

        def _forward(self, batch, **kwargs):
            return {"action_dist_inputs": self.pi(batch["obs"])}

    module = PolicyOnly(observation_space=gym.spaces.Box(-1, 1, (4,)), action_space=gym.spaces.Discrete(3))
    with pytest.raises(TypeError, match=r"PolicyOnly cannot be a teacher: it lacks a value function"):
        RLlibTeacher(module)


def test_gym_env_episodes_match_our_env(rllib_cfg):
    """reset() after a done step gives the episode our vec env's autoreset step starts."""
    settings = settings_for(rllib_cfg, GAME, train=True)  # smoke: episodes end within 24 steps
    gym_env = ByotGymEnv({"game": GAME, "settings": settings})
    vec = make_vec_env(GAME, 1, settings, seed=7)
    obs, _ = gym_env.reset(seed=7)
    ours = vec.reset()[0]
    actions = np.random.default_rng(0).integers(0, 6, 100)
    episodes = 0
    for a in actions:
        np.testing.assert_array_equal(obs, ours)
        obs, reward, term, trunc, _ = gym_env.step(a)
        ours_b, reward_b, term_b, trunc_b = vec.step(np.array([a]))
        ours = ours_b[0]
        assert (reward, term, trunc) == (reward_b[0], term_b[0], trunc_b[0])
        if term or trunc:
            episodes += 1
            obs, _ = gym_env.reset()
            ours = vec.step(np.array([0]))[0][0]  # our autoreset step
    assert episodes >= 3
    assert obs.dtype == np.uint8 and gym_env.observation_space.contains(obs)


def test_unmet_resources_and_unmapped_settings_are_refused(rllib_cfg, monkeypatch):
    import ray

    from byot_ray.config import ConfigError
    from byot_ray.rllib.expert import _check_resources

    monkeypatch.setattr(ray, "available_resources", lambda: {"CPU": 0.5})
    with pytest.raises(PlacementError, match=r"RLlib PPO needs 1 CPUs .* Ray has 0.5 available"):
        _check_resources(rllib_ppo_config(GAME, rllib_cfg))
    with pytest.raises(ConfigError, match="ppo.clip_vloss"):
        rllib_ppo_config(GAME, load_config("configs/smoke.yaml", OVERRIDES + ["ppo.clip_vloss=true"]))
