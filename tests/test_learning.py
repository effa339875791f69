"""The PPO fine-tuner alone learns a real MinAtar game (the fast version of the learning
check; benchmarks/minatar_experts.py is the long one, 1M steps per game)."""

import pytest
import torch

from byot_ray.config import FinetuneConfig, MinAtarSettings, PPOConfig
from byot_ray.envs import make_vec_env
from byot_ray.learning.evaluation import evaluate_policy
from byot_ray.learning.models import build_model
from byot_ray.learning.ppo import PPOFineTuner
from byot_ray.reporting.references import minatar_reference_scores


@pytest.mark.slow
def test_ppo_lifts_breakout_clearly_above_random(all_cores):
    torch.manual_seed(0)
    env = make_vec_env("breakout", 64, MinAtarSettings(), seed=0)
    model = build_model("minatar_cnn", env.spec.obs_shape, 6)
    tuner = PPOFineTuner(model, env, PPOConfig(horizon=128), FinetuneConfig(updates=20), "breakout", 0, seed=0)
    tuner.run()  # 20 updates x 128 steps x 64 envs = 163,840 env steps
    scores = evaluate_policy(model, make_vec_env("breakout", 16, MinAtarSettings(), seed=99), episodes=32).scores
    random_score = minatar_reference_scores("random")["breakout"]  # 0.52
    assert scores.mean() > 3 * random_score, (scores.mean(), random_score)
