"""Offline BYOT: the BYOT loop with fixed expert teachers (paper Sec. V-B).

Each game's expert (a checkpoint of an ``algo=ppo_experts`` run, ``expert_checkpoints``)
only collects ``finetune.buffer_rollouts`` rollouts labelled with its logits and values;
they are distilled into the student exactly as in BYOT. Nothing fine-tunes, so an
iteration is ``buffer_rollouts`` x T x N env steps per game.
"""

from __future__ import annotations

import ray

from byot_ray.algorithms.byot import BYOT
from byot_ray.config import Config, ConfigError


class OfflineBYOT(BYOT):
    name = "offline"

    @classmethod
    def steps_per_iteration(cls, cfg: Config) -> int:
        return cfg.finetune.buffer_rollouts * cfg.ppo.horizon * cfg.envs.num_envs

    @classmethod
    def spawns_teachers(cls) -> bool:
        return False

    @classmethod
    def check_config(cls, cfg: Config) -> None:
        if not cfg.expert_checkpoints:
            raise ConfigError("expert_checkpoints: algo=offline needs a mapping game -> checkpoint path")
        if cfg.ppo.target_kl is not None:
            raise ConfigError("ppo.target_kl: algo=offline runs no PPO updates (its experts are fixed); "
                              "leave it null")
        if cfg.finetune.keep_optimizer_state:
            raise ConfigError("finetune.keep_optimizer_state: algo=offline trains no teachers; leave it false")

    @classmethod
    def check_inputs(cls, cfg: Config, games: list[str]) -> None:
        from byot_ray.runtime.checkpoint import load_checkpoint

        missing = [g for g in games if g not in cfg.expert_checkpoints]
        if missing:
            raise ConfigError(f"expert_checkpoints: no checkpoint for {missing}")
        for g in games:
            if not load_checkpoint(cfg.expert_checkpoints[g])["student"]:
                raise ConfigError(f"expert_checkpoints.{g}: {cfg.expert_checkpoints[g]!r} holds no network "
                                  "(expected an expert exported by algo=ppo_experts)")

    def start(self, resumed: bool) -> None:
        from byot_ray.runtime.checkpoint import load_checkpoint

        super().start(resumed)
        self.expert_refs = [ray.put(load_checkpoint(self.cfg.expert_checkpoints[g])["student"])
                            for g in self.games]

    def restored(self) -> None:
        self.weights_ref = self.central.weights.remote()

    def fine_tune(self) -> tuple[list[dict], list]:
        """Steps 1-3 without training: every expert collects its final batch."""
        calls = [t.collect_final_batch.options(num_returns=2).remote(ref)
                 for t, ref in zip(self.per_game, self.expert_refs)]
        return ray.get([m for m, _ in calls]), [table for _, table in calls]
