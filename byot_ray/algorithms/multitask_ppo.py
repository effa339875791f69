"""Naive multi-task PPO (the paper's gradient-space baseline): one shared network; every
update plays the current weights on every game (``RolloutCollector``s, in parallel) and
takes PPO steps on the mean of the per-game gradients, each clipped on its own
(``MultiGameLearner``, ``finetune.multigame_clip``).

An iteration is N_F = ``finetune.updates`` such updates, so evaluation and checkpoints
fall on the same env-step marks as BYOT's; ``finetune.lr`` / ``max_grad_norm`` are the
shared learner's (see ``FinetuneConfig``).
"""

from __future__ import annotations

from byot_ray.algorithms.base import Algorithm, IterationResult
from byot_ray.runtime.collector import RolloutCollector
from byot_ray.runtime.learner import MultiGameLearner


class MultiTaskPPO(Algorithm):
    name = "multitask_ppo"
    game_actor = RolloutCollector
    central_actor = MultiGameLearner
    central_kwargs = {"method": "sum"}
    combines_game_gradients = True

    def start(self, resumed: bool) -> None:
        self.weights_ref = self.central.weights.remote()

    def restored(self) -> None:
        self.weights_ref = self.central.weights.remote()

    def iteration(self) -> IterationResult:
        for _ in range(self.cfg.finetune.updates):  # rollouts of every game -> one multi-game update
            calls = [c.collect.options(num_returns=2).remote(self.weights_ref) for c in self.per_game]
            game_metrics = self.run.gather([m for m, _ in calls])
            self.weights_ref, metrics_ref = self.central.update.options(num_returns=2).remote(
                *[rollout for _, rollout in calls])
            learner_metrics = self.run.get_outputs(metrics_ref, self.weights_ref)
            del calls
        return IterationResult(metrics={f"learner/{k}": v for k, v in learner_metrics.items()},
                               game_metrics=game_metrics)

    def eval_targets(self):
        return [(self.weights_ref, None)]
