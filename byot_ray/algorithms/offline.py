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

    spawns_teachers = False
    trains_per_game = False  # experts only collect: buffer_rollouts may exceed N_F

    @classmethod
    def check_config(cls, cfg: Config) -> None:
        super().check_config(cfg)
        if not cfg.expert_checkpoints:
            raise ConfigError("expert_checkpoints: algo=offline needs a mapping game -> checkpoint path")
        foreign = {g: s for g, s in cfg.expert_checkpoints.items() if s.startswith(("rllib:", "python:"))}
        if foreign:
            raise ConfigError(f"expert_checkpoints: algo=offline replays byot_ray expert checkpoints only, got "
                              f"{foreign}; algo=offline_pd distils from any teacher")
        if cfg.ppo.target_kl is not None:
            raise ConfigError("ppo.target_kl: algo=offline runs no PPO updates (its experts are fixed); "
                              "leave it null")

    @classmethod
    def load_inputs(cls, cfg: Config, games: list[str]) -> list[dict]:
        """Each game's expert weights, read once and checked before Ray starts."""
        from byot_ray.runtime.checkpoint import load_checkpoint

        missing = [g for g in games if g not in cfg.expert_checkpoints]
        if missing:
            raise ConfigError(f"expert_checkpoints: no checkpoint for {missing}")
        experts = [load_checkpoint(cfg.expert_checkpoints[g])["student"] for g in games]
        for g, weights in zip(games, experts):
            if not weights:
                raise ConfigError(f"expert_checkpoints.{g}: {cfg.expert_checkpoints[g]!r} holds no network "
                                  "(expected an expert exported by algo=ppo_experts)")
        return experts

    def start(self, resumed: bool) -> None:
        super().start(resumed)
        self.expert_refs = [ray.put(weights) for weights in self.inputs]  # one object per expert
        self.inputs = None  # the object store holds them now

    def fine_tune(self) -> tuple[list[dict], list]:
        """Steps 1-3 without training: every expert collects its final batch."""
        calls = [t.collect_final_batch.options(num_returns=2).remote(ref)
                 for t, ref in zip(self.per_game, self.expert_refs)]
        return self.run.gather([m for m, _ in calls]), [table for _, table in calls]
