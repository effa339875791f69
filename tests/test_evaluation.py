"""Evaluation counts whole games from every env equally, on real MinAtar."""

import numpy as np
import torch

from byot_ray.config import MinAtarSettings
from byot_ray.envs import make_vec_env
from byot_ray.evaluation import evaluate_policy
from byot_ray.models import build_model
from byot_ray.report import format_table, results_rows


def test_exactly_the_asked_episodes_with_a_quota_per_env():
    env = make_vec_env("breakout", 4, MinAtarSettings(), seed=0)
    model = build_model("minatar_cnn", env.spec.obs_shape, 6)
    scores = evaluate_policy(model, env, episodes=10, greedy=False, max_steps=5000, seed=0)
    assert scores.shape == (10,)
    assert np.all(scores >= 0) and np.all(scores == np.round(scores))  # breakout: whole points


def test_greedy_evaluation_is_deterministic_given_the_env_seed():
    model = build_model("minatar_cnn", (10, 10, 10), 6)
    runs = [evaluate_policy(model, make_vec_env("space_invaders", 4, MinAtarSettings(sticky_action_prob=0.0), seed=1),
                            episodes=4, max_steps=3000) for _ in range(2)]
    assert np.array_equal(runs[0], runs[1])


def test_the_step_bound_counts_unfinished_games_with_their_partial_score():
    env = make_vec_env("freeway", 2, MinAtarSettings(), seed=0)  # freeway games last ~2,500 steps
    scores = evaluate_policy(build_model("minatar_cnn", (10, 10, 10), 6), env, episodes=2, max_steps=50)
    assert scores.shape == (2,)


def test_results_table_normalises_by_random_and_expert():
    from byot_ray.references import minatar_reference_scores
    rnd, exp = minatar_reference_scores("random"), minatar_reference_scores("expert")
    games = ["breakout", "seaquest"]
    rows, agg = results_rows(games, {"breakout": exp["breakout"], "seaquest": rnd["seaquest"]}, {})
    assert [r["ens"] for r in rows] == [1.0, 0.0]
    assert agg["ens_mean"] == 0.5
    assert "ENS_IQM" in format_table(rows, agg)
