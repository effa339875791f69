"""Evaluator actor: plays the greedy student on the evaluation settings, game by game.

It runs beside the next fine-tuning phase (the driver collects its result later), so
evaluation costs wall time only where the cores are short. Every evaluation of a game
starts from the same freshly seeded envs (``byot_ray.seeding.eval_seed``), so its scores
are a function of the weights alone: two evaluations play the same starting conditions,
and a resumed run evaluates exactly as an uninterrupted one.
"""

from __future__ import annotations

import time

import torch

from byot_ray.evaluation import evaluate_game, score_summary
from byot_ray.runtime.common import ModelShape, actor_setup, make_model


class Evaluator:
    role = "evaluator"

    def __init__(self, games: list[str], cfg_dict: dict, shape: ModelShape, seed: int,
                 torch_threads: int = 1):
        self.cfg = actor_setup(cfg_dict, torch_threads)
        self.games = games
        self.seed = seed
        self.model = make_model(self.cfg, shape)

    def evaluate(self, weights: dict[str, torch.Tensor], games: list[str] | None = None,
                 episodes: int | None = None) -> dict[str, dict]:
        """Per game: mean score, its 95% interval over episodes, every episode's score and
        length, and the wall time."""
        self.model.load_state_dict(weights)
        out = {}
        for game in games or self.games:
            t = time.perf_counter()
            gid = self.games.index(game)
            played = evaluate_game(self.cfg, game, gid, self.model, self.seed, episodes or self.cfg.eval.episodes)
            out[game] = {**score_summary(played.scores), "episodes": len(played),
                         "scores": played.scores.tolist(), "lengths": played.lengths.tolist(),
                         "truncated": int(played.truncated.sum()),
                         "eval_s": time.perf_counter() - t}
        return out
