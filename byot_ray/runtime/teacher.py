"""TeacherWorker: one Ray actor per game, named ``teacher:<game>`` in the dashboard.

It owns the game's training envs and a PPO fine-tuner. Each iteration it is handed the
student's weights (one object shared by every teacher), copies them (spawn), fine-tunes
N_F updates and returns its metrics plus the final batch as an Arrow table, which Ray
keeps in the object store until the distiller reads it.
"""

from __future__ import annotations

import time

import torch

from byot_ray.envs import make_vec_env
from byot_ray.ppo import PPOFineTuner
from byot_ray.runtime.codec import bytes_per_transition, encode_final_batch, serialize_table
from byot_ray.runtime.common import ModelShape, StatefulActor, actor_setup, make_model, settings_for, state_dict_cpu


class TeacherWorker(StatefulActor):
    def __init__(self, game: str, game_id: int, cfg_dict: dict, shape: ModelShape, seed: int,
                 torch_threads: int = 1, device: str = "cpu"):
        cfg = actor_setup(cfg_dict, torch_threads)
        self.game, self.game_id = game, game_id
        self.env = make_vec_env(game, cfg.envs.num_envs, settings_for(cfg, game, train=True),
                                seed=seed, num_threads=torch_threads)
        self.frame_stack = self.env.spec.frame_stack
        self.ship_compression = cfg.distill.ship_compression
        # A single-game expert trains from this initialisation: seed it, or the run is not
        # reproducible (a Ray worker's global RNG state is not a fresh process's).
        torch.manual_seed(seed)
        model = make_model(cfg, shape)
        self.finetuner = PPOFineTuner(model, self.env, cfg.ppo, cfg.finetune, game, game_id,
                                      device=device, seed=seed)

    def finetune(self, student_state: dict[str, torch.Tensor], updates: int | None = None,
                 train: bool = True):
        """Spawn from ``student_state``, fine-tune, and return ``(metrics, final_batch_table)``.

        ``train=False`` only collects the final batch (offline BYOT: the weights are an
        expert's and stay fixed).
        """
        self.finetuner.load_student(student_state)
        result = self.finetuner.run(updates, train=train)
        t = time.perf_counter()
        table = encode_final_batch(result.final_batch, self.frame_stack)
        bpt, rows = bytes_per_transition(table), table.num_rows
        if self.ship_compression != "none":
            table = serialize_table(table, compression=self.ship_compression)
            bpt = table.size / rows
        metrics = dict(result.metrics, game=self.game, encode_s=time.perf_counter() - t,
                       bytes_per_transition=bpt, transitions=rows)
        return metrics, table

    def collect(self, weights: dict[str, torch.Tensor]):
        """Gradient-space baselines: one rollout with the shared network's ``weights``, GAE
        applied here, flattened for the multi-game learner. Returns ``(metrics, rollout)``."""
        from byot_ray.multitask import GameRollout
        from byot_ray.ppo import compute_gae

        self.finetuner.model.load_state_dict(weights)
        t = time.perf_counter()
        r = self.finetuner.collect_rollout()
        cfg = self.finetuner.ppo
        adv, ret = compute_gae(r.rewards, r.values, r.last_value, r.terminated, r.truncated,
                               cfg.gamma, cfg.gae_lambda)
        rollout = GameRollout(self.game_id, r.obs.flatten(0, 1), r.actions.flatten(), r.logprobs.flatten(),
                              r.values.flatten(), adv.flatten(), ret.flatten(), r.valid.flatten())
        metrics = {"game": self.game, "rollout_s": time.perf_counter() - t,
                   "env_steps": float(r.rewards.numel())}
        if self.finetuner.recent_returns:
            metrics["train_return"] = float(sum(self.finetuner.recent_returns) / len(self.finetuner.recent_returns))
        return metrics, rollout

    def train_own(self, updates: int | None = None):
        """Single-game PPO expert: keep training this actor's own network (no spawn)."""
        self.require_live()  # a restarted expert must be restored, not retrained from scratch
        result = self.finetuner.run(updates)
        return dict(result.metrics, game=self.game)

    def set_weights(self, weights: dict[str, torch.Tensor], optimizer: dict | None = None) -> None:
        self.finetuner.model.load_state_dict(weights)
        if optimizer is not None:
            self.finetuner.optimizer.load_state_dict(optimizer)
        self.live = True

    def optimizer_state(self) -> dict:
        from byot_ray.runtime.distiller import _to_cpu
        return _to_cpu(self.finetuner.optimizer.state_dict())

    def weights(self) -> dict[str, torch.Tensor]:
        """The teacher's parameters after its last phase (the centroid ablation needs them)."""
        return state_dict_cpu(self.finetuner.model)

    def env_steps(self) -> int:
        return self.finetuner.env_steps

    def ping(self) -> str:
        return self.game
