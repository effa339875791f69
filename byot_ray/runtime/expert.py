"""The single-game PPO experts of ``algo=ppo_experts``.

``ExpertLearner`` (one per game, ``expert:<game>``) keeps training its own network on its
game. ``ExpertsKeeper`` is the run's central actor: it holds every expert's latest
weights and Adam state so that they are checkpointed and restored like a student, and
exports one checkpoint per game for offline BYOT.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from byot_ray.learning.checkpoint import rng_state, save_checkpoint
from byot_ray.learning.model_setup import ModelShape, to_cpu
from byot_ray.runtime.common import CentralActor, StatefulActor, actor_setup
from byot_ray.runtime.game_worker import GameWorker


class ExpertLearner(GameWorker, StatefulActor):
    role = "expert"

    def train(self, updates: int | None = None) -> dict:
        """N_F (or ``updates``) more PPO updates of this game's own network (no spawn)."""
        self.require_live()  # a restarted expert must be restored, not retrained from scratch
        result = self.finetuner.run(updates)
        return dict(result.metrics, game=self.game, instance=self.instance)

    def get_state(self) -> dict:
        return {"weights": self.weights(), "optimizer": to_cpu(self.finetuner.optimizer.state_dict())}

    def set_state(self, weights: dict[str, torch.Tensor], optimizer: dict | None = None) -> None:
        self.finetuner.model.load_state_dict(weights)
        if optimizer is not None:
            self.finetuner.optimizer.load_state_dict(optimizer)
        self.live = True


class ExpertsKeeper(CentralActor):
    role = "experts"

    def __init__(self, cfg_dict: dict, shape: ModelShape, seed: int, torch_threads: int = 1,
                 device: str = "cpu"):
        actor_setup(cfg_dict, 1)
        self.experts: dict[str, dict] = {}

    def weights(self) -> dict:
        return {}  # no shared network: each expert is evaluated with its own weights

    def keep(self, games: list[str], state_refs: list) -> None:
        """Take every expert's ``get_state()`` (object references, fetched here)."""
        import ray  # deferred: a config check imports this class's algorithm, and must not import Ray

        self.require_live()
        for g, state in zip(games, ray.get(list(state_refs))):
            self.experts[g] = state

    def expert(self, game: str) -> tuple[dict, dict]:
        e = self.experts[game]
        return e["weights"], e["optimizer"]

    def get_state(self) -> dict:
        self.require_live()
        return {"student": {}, "optimizer": {}, "experts": self.experts}

    def set_state(self, state: dict) -> None:
        self.experts = dict(state.get("experts", {}))
        self.live = True

    def export(self, directory: str, env_steps: int) -> list[str]:
        """One checkpoint per game, in the format ``expert_checkpoints`` read (``algo=offline_pd``)."""
        out = []
        for g, e in self.experts.items():
            p = save_checkpoint(Path(directory) / g, {
                "student": e["weights"], "optimizer": e["optimizer"], "iteration": 0,
                "env_steps_per_game": env_steps, "rng": rng_state(), "game": g,
                "run_state": json.dumps({"iteration": 0, "env_steps_per_game": env_steps})})
            out.append(str(p))
        return out
