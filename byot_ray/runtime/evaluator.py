"""Evaluator actor: plays the greedy student on the evaluation settings, game by game.

It runs beside the next fine-tuning phase (the driver collects its result later), so
evaluation costs wall time only where the cores are short.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from byot_ray.envs import make_vec_env
from byot_ray.evaluation import evaluate_policy
from byot_ray.runtime.common import ModelShape, actor_setup, make_model, settings_for


class Evaluator:
    role = "evaluator"

    def __init__(self, games: list[str], cfg_dict: dict, shape: ModelShape, seed: int,
                 torch_threads: int = 1):
        self.cfg = actor_setup(cfg_dict, torch_threads)
        self.games = games
        self.seed = seed
        self.model = make_model(self.cfg, shape)
        self.envs = {}

    def _env(self, game: str):
        if game not in self.envs:  # built lazily, kept: EnvPool pools are costly to create
            gid = self.games.index(game)
            self.envs[game] = make_vec_env(game, self.cfg.envs.eval_num_envs,
                                           settings_for(self.cfg, game, train=False),
                                           seed=self.seed + 10_000 + gid)
        return self.envs[game]

    def evaluate(self, weights: dict[str, torch.Tensor], games: list[str] | None = None,
                 episodes: int | None = None) -> dict[str, dict]:
        """Per game: mean score, std, the episode scores and the wall time."""
        self.model.load_state_dict(weights)
        out = {}
        for game in games or self.games:
            t = time.perf_counter()
            scores = evaluate_policy(self.model, self._env(game), episodes or self.cfg.eval.episodes,
                                     game_id=self.games.index(game), greedy=self.cfg.eval.greedy,
                                     max_steps=self.cfg.eval.max_steps, seed=self.seed)
            out[game] = {"score": float(np.mean(scores)) if len(scores) else float("nan"),
                         "std": float(np.std(scores)) if len(scores) else float("nan"),
                         "episodes": int(len(scores)), "scores": scores.tolist(),
                         "eval_s": time.perf_counter() - t}
        return out
