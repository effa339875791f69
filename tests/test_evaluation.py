"""The evaluation protocol (paper Appendix B), checked against answers known in advance.

A fake vector env whose games have fixed lengths and fixed scores: the evaluation must
return exactly those scores, exactly ``episodes`` of them, each env its even share, and
no game cut short. The old protocol (one step bound for the whole evaluation, unfinished
games counted at their partial score) fails these tests.
"""

import math

import numpy as np
import pytest
import torch
import torch.nn as nn

from byot_ray import seeding
from byot_ray.config import ConfigError, MinAtarSettings, load_config
from byot_ray.envs import make_vec_env
from byot_ray.envs.base import EnvSpec, VecEnv
from byot_ray.learning.evaluation import EvaluationError, episode_shares, evaluate_policy, score_summary
from byot_ray.learning.models import build_model
from byot_ray.reporting.scoring import format_table, results_rows


class FixedGames(VecEnv):
    """Env ``i`` plays games of ``lengths[i]`` agent steps; game k of env i scores
    ``score(i, k)``: 1 point on its first step, the rest on its last (so a game cut short
    shows a partial score). Next-step autoreset as in ``envs.base``. A game longer than
    ``max_episode_steps`` is truncated there, with what it has scored."""

    def __init__(self, lengths: list[int], max_episode_steps: int = 100_000, never_ends: bool = False):
        self.num_envs = len(lengths)
        self.lengths = lengths
        self.max_episode_steps = max_episode_steps
        self.never_ends = never_ends
        self.spec = EnvSpec("fake", "minatar", (1, 2, 2), 3, 1, 1)

    @staticmethod
    def score(i: int, k: int) -> float:
        return 100.0 * i + k + 1.0

    def reset(self):
        self.t = np.zeros(self.num_envs, np.int64)
        self.k = np.zeros(self.num_envs, np.int64)
        self.pending_reset = np.zeros(self.num_envs, np.bool_)
        self.got = np.zeros(self.num_envs)
        return np.zeros((self.num_envs, 1, 2, 2), np.uint8)

    def step(self, actions):
        n = self.num_envs
        reward = np.zeros(n, np.float32)
        term, trunc = np.zeros(n, np.bool_), np.zeros(n, np.bool_)
        for i in range(n):
            if self.pending_reset[i]:  # autoreset step: action ignored, reward 0
                self.pending_reset[i], self.t[i], self.got[i] = False, 0, 0.0
                self.k[i] += 1
                continue
            self.t[i] += 1
            full = self.score(i, int(self.k[i]))
            last = self.t[i] == self.lengths[i] and not self.never_ends
            reward[i] = 1.0 if self.t[i] == 1 else (full - 1.0 if last else 0.0)
            term[i] = last
            trunc[i] = not last and self.t[i] >= self.max_episode_steps and not self.never_ends
            self.pending_reset[i] = term[i] or trunc[i]
        return np.zeros((n, 1, 2, 2), np.uint8), reward, term, trunc


class ConstantPolicy(nn.Module):
    def forward(self, obs, game_ids):
        return torch.zeros(obs.shape[0], 3), torch.zeros(obs.shape[0])


def test_every_game_is_whole_and_each_env_plays_its_share():
    # 4 envs, 10 games -> shares 3, 3, 2, 2. The long env's games (10,000 steps) outlast any
    # per-game share of the old 27,000-step bound (27,000 / 3 = 9,000 steps a game).
    lengths = [10_000, 7, 3, 10_000]
    played = evaluate_policy(ConstantPolicy(), FixedGames(lengths), episodes=10)
    want = [(i, k) for k in range(3) for i in range(4) if k < [3, 3, 2, 2][i]]
    assert played.scores.tolist() == [FixedGames.score(i, k) for i, k in want]
    assert played.lengths.tolist() == [lengths[i] for i, _ in want]
    assert len(played) == 10 and not played.truncated.any()


def test_a_short_game_env_is_not_counted_more_often_than_its_share():
    # env 0's games are 100x shorter; it must still contribute only its share
    played = evaluate_policy(ConstantPolicy(), FixedGames([50, 5000]), episodes=6)
    assert sorted(played.scores.tolist()) == [1.0, 2.0, 3.0, 101.0, 102.0, 103.0]


def test_a_game_cut_by_the_envs_own_limit_counts_as_finished_at_its_score():
    played = evaluate_policy(ConstantPolicy(), FixedGames([30, 8], max_episode_steps=20), episodes=4)
    # env 0's games hit the 20-step limit having scored only their first point
    assert played.scores.tolist() == [1.0, 101.0, 1.0, 102.0]
    assert played.truncated.tolist() == [True, False, True, False]
    assert played.lengths.tolist() == [20, 8, 20, 8]


def test_an_env_that_never_ends_a_game_fails_loudly_instead_of_counting_partial_games():
    with pytest.raises(EvaluationError, match="unfinished.*does not honour its episode limit"):
        evaluate_policy(ConstantPolicy(), FixedGames([5, 5], never_ends=True, max_episode_steps=1000),
                        episodes=2)


def test_shares_split_evenly():
    assert episode_shares(10, 4) == [3, 3, 2, 2]
    assert episode_shares(256, 32) == [8] * 32
    assert episode_shares(3, 8) == [1, 1, 1, 0, 0, 0, 0, 0]


def test_score_interval_is_the_student_t_interval_of_the_mean():
    s = score_summary(np.array([1.0, 2.0, 3.0, 4.0]))
    half = 3.182446305284263 * np.std([1, 2, 3, 4], ddof=1) / 2  # t_{0.975, 3}
    assert s["score"] == 2.5 and math.isclose(s["ci_low"], 2.5 - half) and math.isclose(s["ci_high"], 2.5 + half)
    assert score_summary(np.array([7.0, 7.0]))["ci_low"] == 7.0
    assert math.isnan(score_summary(np.array([7.0]))["ci_low"])


def test_real_minatar_games_are_whole_games():
    # freeway: every game lasts exactly 2,501 actions (its timer; also the stored random reference)
    env = make_vec_env("freeway", 2, MinAtarSettings(), seed=0)
    played = evaluate_policy(build_model("minatar_cnn", env.spec.obs_shape, 6), env, episodes=3)
    assert played.lengths.tolist() == [2501, 2501, 2501]


def test_greedy_evaluation_is_deterministic_given_the_env_seed():
    model = build_model("minatar_cnn", (10, 10, 10), 6)
    runs = [evaluate_policy(model, make_vec_env("space_invaders", 4, MinAtarSettings(sticky_action_prob=0.0), seed=1),
                            episodes=4).scores for _ in range(2)]
    assert np.array_equal(runs[0], runs[1])


def test_evaluation_seeds_are_apart_from_training_and_across_run_seeds():
    def env_range(start, n):
        return set(range(start, start + n))

    train, evals = set(), {}
    for s in list(range(0, 12)) + [seeding.MAX_SEED]:
        for g in (0, 1, 39, seeding.MAX_GAMES - 1):
            block = env_range(seeding.eval_seed(s, g), seeding.MAX_ENVS)
            assert not any(block & other for other in evals.values()), (s, g)
            evals[(s, g)] = block
            train |= env_range(seeding.train_seed(s, g), seeding.MAX_TRAIN_ENVS)
    assert not train & set().union(*evals.values())
    assert max(max(b) for b in evals.values()) < 2**31  # EnvPool's seed is an int32
    # one game's training envs in seed s and s+1 never share a seed either
    assert not env_range(seeding.train_seed(0, 5), seeding.MAX_TRAIN_ENVS) & env_range(seeding.train_seed(1, 5), 1)


def test_config_refuses_seeds_and_sizes_outside_the_disjoint_ranges():
    with pytest.raises(ConfigError, match=r"^seed: expected a value in \[0, 8191\]"):
        load_config("configs/smoke.yaml", ["seed=8192"])
    with pytest.raises(ConfigError, match=r"^envs.eval_num_envs: expected a value in \[1, 1024\]"):
        load_config("configs/smoke.yaml", ["envs.eval_num_envs=2000"])


def test_the_removed_step_bound_is_refused_with_the_reason():
    with pytest.raises(ConfigError, match="^eval.max_steps: removed; evaluation plays whole games"):
        load_config("configs/smoke.yaml", ["eval.max_steps=100"])


def test_results_table_normalises_by_random_and_expert_and_shows_the_interval():
    from byot_ray.reporting.references import minatar_expert, minatar_reference_scores
    games = ["breakout", "seaquest"]
    rnd, exp = minatar_reference_scores("random"), minatar_expert(games)[0]
    rows, agg = results_rows(games, {"breakout": exp["breakout"], "seaquest": rnd["seaquest"]}, {},
                             {"breakout": [1.25, 2.5], "seaquest": [math.nan, math.nan]})
    assert [r["ens"] for r in rows] == [1.0, 0.0]
    assert agg["ens_mean"] == 0.5
    table = format_table(rows, agg)
    assert "ENS_IQM" in table and "[1.25, 2.50]" in table


def test_visited_states_are_every_envs_observation_at_every_step_in_order():
    """A counting env: env i at vector step t shows t * 10 + i, so the states a policy
    visits are known exactly; the actions it took are what the env saw."""
    from byot_ray.learning.evaluation import visited_states

    class Counting(FixedGames):
        def reset(self):
            self.calls, self.actions = 0, []
            return self._obs()

        def _obs(self):
            o = np.zeros((self.num_envs, 1, 2, 2), np.uint8)
            o[:, 0, 0, 0] = self.calls * 10 + np.arange(self.num_envs)
            return o

        def step(self, actions):
            self.calls += 1
            self.actions.append(np.asarray(actions).copy())
            z = np.zeros(self.num_envs)
            return self._obs(), z.astype(np.float32), z.astype(bool), z.astype(bool)

    class Prefers2(nn.Module):
        def forward(self, obs, game_ids):
            return torch.tensor([[0.0, 1.0, 2.0]]).repeat(obs.shape[0], 1), torch.zeros(obs.shape[0])

    env = Counting([1, 1, 1])
    states = visited_states(Prefers2(), env, steps=4)
    assert states.shape == (12, 1, 2, 2)
    assert states[:, 0, 0, 0].tolist() == [t * 10 + i for t in range(4) for i in range(3)]
    assert [a.tolist() for a in env.actions] == [[2, 2, 2]] * 4  # greedy: the argmax
    sampled = visited_states(Prefers2(), env, steps=50, greedy=False, seed=0)
    assert len(sampled) == 150 and len({int(a) for a in np.concatenate(env.actions)}) == 3


@pytest.mark.subprocess
def test_games_played_at_once_in_worker_processes_score_exactly_as_one_after_the_other():
    """``evaluate_games(workers=2)`` (the benchmarks' final evaluations on 2 cores) gives
    the sequential scores to the last digit: a game's are a function of its policy and seeds."""
    from pathlib import Path

    from byot_ray.learning.evaluation import evaluate_games

    cfg = load_config(Path(__file__).resolve().parent.parent / "configs/smoke.yaml", ["eval.episodes=6"])
    games = ["breakout", "freeway", "asterix"]
    torch.manual_seed(0)
    policies = {g: build_model("minatar_cnn", (10, 10, 10), 6) for g in games}  # a network per game
    one_by_one = evaluate_games(cfg, games, policies, seed=3, episodes=6)
    at_once = evaluate_games(cfg, games, policies, seed=3, episodes=6, workers=2)
    assert list(at_once) == games and at_once == one_by_one
    assert len({v["score"] for v in one_by_one.values()}) > 1  # three games, three different answers
