"""RolloutCollector: one Ray actor per game (``collector:<game>``) for the gradient-space
baselines (multi-task PPO, PCGrad): it plays the shared network on its game and hands
one GAE-labelled rollout per update to the multi-game learner."""

from __future__ import annotations

import time

import torch

from byot_ray.learning.multitask import GameRollout
from byot_ray.learning.ppo import compute_gae
from byot_ray.runtime.game_worker import GameWorker


class RolloutCollector(GameWorker):
    role = "collector"

    def collect(self, weights: dict[str, torch.Tensor]):
        """One rollout with the shared network's ``weights``, GAE applied here, flattened
        for the learner. Returns ``(metrics, rollout)`` (call with num_returns=2)."""
        self.finetuner.model.load_state_dict(weights)
        t = time.perf_counter()
        r = self.finetuner.collect_rollout()
        ppo = self.finetuner.ppo
        adv, ret = compute_gae(r.rewards, r.values, r.last_value, r.terminated, r.truncated,
                               ppo.gamma, ppo.gae_lambda)
        rollout = GameRollout(self.game_id, r.obs.flatten(0, 1), r.actions.flatten(), r.logprobs.flatten(),
                              r.values.flatten(), adv.flatten(), ret.flatten(), r.valid.flatten())
        metrics = {"game": self.game, "instance": self.instance, "rollout_s": time.perf_counter() - t,
                   "env_steps": float(r.rewards.numel())}
        returns = self.finetuner.recent_returns
        if returns:
            metrics["train_return"] = float(sum(returns) / len(returns))
        return metrics, rollout
