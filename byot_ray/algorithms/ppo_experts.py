"""Independent single-game PPO experts: the upper reference of the comparison, and the
teachers of offline distillation (``algo=offline_pd``'s ``expert_checkpoints``; exported to
``<run>/experts/<game>/latest.pt`` at the end).

Each game's ``ExpertLearner`` trains its own network N_F PPO updates per iteration, all
games in parallel; the ``ExpertsKeeper`` keeps every expert's weights and Adam state for
checkpoints, and each expert is evaluated on its own game.
"""

from __future__ import annotations

from byot_ray.algorithms.base import Algorithm, IterationResult
from byot_ray.runtime.expert import ExpertLearner, ExpertsKeeper


class PPOExperts(Algorithm):
    name = "ppo_experts"
    game_actor = ExpertLearner
    central_actor = ExpertsKeeper

    def start(self, resumed: bool) -> None:
        if resumed:
            self.restored()
        else:
            self.run.gather([e.begin.remote() for e in self.per_game])

    def restored(self) -> None:
        """Each expert's own network and Adam, from the keeper."""
        self.run.gather([e.set_state.remote(*self.run.get(self.central.expert.remote(g)))
                         for g, e in zip(self.games, self.per_game)])

    def iteration(self) -> IterationResult:
        game_metrics = self.run.gather([e.train.remote() for e in self.per_game])
        self.run.get(self.central.keep.remote(self.games, [e.get_state.remote() for e in self.per_game]))
        return IterationResult(game_metrics=game_metrics)

    def eval_targets(self):
        return [(e.weights.remote(), [g]) for g, e in zip(self.games, self.per_game)]

    def finish(self) -> None:
        directory = self.run.run_dir / "experts"
        self.run.get(self.central.export.remote(str(directory), self.run.state.env_steps_per_game))
        self.run.say(f"expert checkpoints (algo=offline_pd's expert_checkpoints) in {directory}")
