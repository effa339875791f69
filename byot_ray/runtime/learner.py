"""Central actors of the baselines (placed where the Distiller would be).

``MultiTaskLearner`` holds the shared network of ``multitask_ppo`` / ``pcgrad`` and takes
one multi-game PPO update per call. ``ExpertsKeeper`` holds the latest weights of the
single-game ``ppo_experts`` so that they are checkpointed like a student.
"""

from __future__ import annotations

from pathlib import Path

import ray
import torch

from byot_ray.multitask import GameRollout, MultiTaskPPOLearner
from byot_ray.runtime.common import StatefulActor, ModelShape, actor_setup, make_model, state_dict_cpu
from byot_ray.runtime.distiller import _to_cpu


class MultiTaskLearner(StatefulActor):
    def __init__(self, cfg_dict: dict, shape: ModelShape, seed: int, torch_threads: int = 1,
                 device: str = "cpu"):
        cfg = actor_setup(cfg_dict, torch_threads)
        torch.manual_seed(seed)
        self.model = make_model(cfg, shape)
        method = "pcgrad" if cfg.algo == "pcgrad" else "sum"
        self.core = MultiTaskPPOLearner(self.model, cfg.ppo, cfg.finetune, method, device, seed)

    def weights(self) -> dict[str, torch.Tensor]:
        return state_dict_cpu(self.model)

    def update(self, *rollouts: GameRollout):
        """One multi-game PPO update; returns ``(new_weights, metrics)`` (num_returns=2)."""
        self.require_live()
        metrics = self.core.update(list(rollouts))
        return self.weights(), metrics

    def get_state(self) -> dict:
        self.require_live()
        return {"student": self.weights(), "optimizer": _to_cpu(self.core.optimizer.state_dict())}

    def set_state(self, state: dict) -> None:
        self.model.load_state_dict(state["student"])
        self.core.optimizer.load_state_dict(state["optimizer"])
        self.live = True


class ExpertsKeeper(StatefulActor):
    def __init__(self, cfg_dict: dict, shape: ModelShape, seed: int, torch_threads: int = 1,
                 device: str = "cpu"):
        actor_setup(cfg_dict, 1)
        self.experts: dict[str, dict] = {}

    def weights(self) -> dict:
        return {}

    def keep(self, games: list[str], weight_refs: list, optimizer_refs: list) -> None:
        self.require_live()
        for g, w, o in zip(games, ray.get(list(weight_refs)), ray.get(list(optimizer_refs))):
            self.experts[g] = {"weights": w, "optimizer": o}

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
        """One checkpoint per game, in the format offline BYOT's ``expert_checkpoints`` read."""
        import json

        from byot_ray.runtime.checkpoint import rng_state, save_checkpoint

        out = []
        for g, e in self.experts.items():
            p = save_checkpoint(Path(directory) / g, {
                "student": e["weights"], "optimizer": e["optimizer"], "iteration": 0,
                "env_steps_per_game": env_steps, "rng": rng_state(), "game": g,
                "run_state": json.dumps({"iteration": 0, "env_steps_per_game": env_steps})})
            out.append(str(p))
        return out
