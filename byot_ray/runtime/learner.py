"""MultiGameLearner: the central actor of the gradient-space baselines (``multitask_ppo``,
``pcgrad``). It holds the one shared network and takes one multi-game PPO update per call
from every game's rollout; ``method`` ("sum" or "pcgrad") is the algorithm's choice."""

from __future__ import annotations

import torch

from byot_ray.learning.model_setup import ModelShape, learner_options, make_model, state_dict_cpu, to_cpu
from byot_ray.learning.multitask import GameRollout, MultiTaskPPOLearner
from byot_ray.runtime.common import CentralActor, actor_setup


class MultiGameLearner(CentralActor):
    role = "learner"

    def __init__(self, cfg_dict: dict, shape: ModelShape, seed: int, torch_threads: int = 1,
                 device: str = "cpu", method: str = "sum"):
        cfg = actor_setup(cfg_dict, torch_threads)
        torch.manual_seed(seed)
        self.model = make_model(cfg, shape)
        self.core = MultiTaskPPOLearner(self.model, cfg.ppo, cfg.finetune, method, device, seed,
                                        **learner_options(cfg))

    def weights(self) -> dict[str, torch.Tensor]:
        return state_dict_cpu(self.model)

    def update(self, *rollouts: GameRollout):
        """One multi-game PPO update; returns ``(new_weights, metrics)`` (num_returns=2)."""
        self.require_live()
        metrics = self.core.update(list(rollouts))
        return self.weights(), metrics

    def get_state(self) -> dict:
        self.require_live()
        return {"student": self.weights(), "optimizer": to_cpu(self.core.optimizer.state_dict())}

    def set_state(self, state: dict) -> None:
        self.model.load_state_dict(state["student"])
        self.core.optimizer.load_state_dict(state["optimizer"])
        self.live = True
