"""Evaluator actor: plays the greedy student on the evaluation settings, game by game.

It runs beside the next fine-tuning phase (the driver collects its result later), so
evaluation costs wall time only where the cores are short. Every evaluation of a game
starts from the same freshly seeded envs (``byot_ray.seeding.eval_seed``), so its scores
are a function of the weights alone: two evaluations play the same starting conditions,
and a resumed run evaluates exactly as an uninterrupted one.

An evaluation the loop waits for (the last one, or each one without ``eval.overlap``)
leaves every other actor idle. With ``eval.spread`` each game is then played by its own
per-game actor (``GameEvaluation``), all games at once on the CPUs the run holds, with
the evaluator's torch threads: the same function of the same weights and seeds, so the
same scores to the last digit, in less wall time.
"""

from __future__ import annotations

import time

import torch

from byot_ray.learning.evaluation import evaluate_game, score_summary
from byot_ray.learning.model_setup import ModelShape, make_model
from byot_ray.runtime.common import actor_setup


def play_games(cfg, model: torch.nn.Module, game_ids: dict[str, int], seed: int, episodes: int,
               played_by: str) -> dict[str, dict]:
    """Per game of ``game_ids`` ({game: its id in the run}): mean score, its 95% interval
    over episodes, every episode's score and length, the wall time and which actor played."""
    out = {}
    for game, gid in game_ids.items():
        t = time.perf_counter()
        played = evaluate_game(cfg, game, gid, model, seed, episodes)
        out[game] = {**score_summary(played.scores), "episodes": len(played),
                     "scores": played.scores.tolist(), "lengths": played.lengths.tolist(),
                     "truncated": int(played.truncated.sum()),
                     "eval_s": time.perf_counter() - t, "played_by": played_by}
    return out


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
        """``play_games`` of ``games`` (default: all) with these weights."""
        self.model.load_state_dict(weights)
        return play_games(self.cfg, self.model, {g: self.games.index(g) for g in games or self.games},
                          self.seed, episodes or self.cfg.eval.episodes, self.role)


class GameEvaluation:
    """What a per-game actor adds to play its own game as the ``Evaluator`` would
    (``eval.spread``). Needs ``self.cfg``, ``self.role``, ``self.game``, ``self.game_id``
    and ``self.shape``; its evaluation network is built once, on the CPU like the
    evaluator's, without touching the actor's random streams."""

    _eval_model: torch.nn.Module | None = None

    def evaluate_own_game(self, weights: dict[str, torch.Tensor], torch_threads: int,
                          episodes: int | None = None) -> dict[str, dict]:
        """``Evaluator.evaluate`` of this actor's game with ``torch_threads`` threads (the
        evaluator's: the same floating-point sums), the actor's own threads restored after."""
        if self._eval_model is None:
            with torch.random.fork_rng(devices=[]):
                self._eval_model = make_model(self.cfg, self.shape)
        self._eval_model.load_state_dict(weights)
        threads = torch.get_num_threads()
        torch.set_num_threads(max(1, int(torch_threads)))
        try:
            return play_games(self.cfg, self._eval_model, {self.game: self.game_id}, self.cfg.seed,
                              episodes or self.cfg.eval.episodes, f"{self.role}:{self.game}")
        finally:
            torch.set_num_threads(threads)
