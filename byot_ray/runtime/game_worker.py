"""What every per-game actor is built on: one game's training envs and one PPO network.

Three roles share this base, each in its own module: the BYOT ``Teacher`` (spawn,
fine-tune, final batch), the ``RolloutCollector`` of the gradient-space baselines and the
single-game ``ExpertLearner``. They are built the same way, with the same seeds, so a
game's envs and initial network do not depend on which role plays it.
"""

from __future__ import annotations

import os
import time

import torch

from byot_ray.envs import make_vec_env, settings_for
from byot_ray.learning.model_setup import ModelShape, learner_options, make_model, state_dict_cpu
from byot_ray.learning.ppo import PPOFineTuner
from byot_ray.runtime.common import actor_setup
from byot_ray.runtime.evaluator import GameEvaluation


class GameWorker(GameEvaluation):
    role = "game"  # the dashboard shows ``<role>:<game>``

    def __init__(self, game: str, game_id: int, cfg_dict: dict, shape: ModelShape, seed: int,
                 torch_threads: int = 1, device: str = "cpu"):
        cfg = actor_setup(cfg_dict, torch_threads)
        self.cfg, self.game, self.game_id, self.shape = cfg, game, game_id, shape
        # which process this is: a Ray restart builds a new one, and the driver counts it
        self.instance = f"{os.getpid()}:{time.time_ns()}"
        self.env = make_vec_env(game, cfg.envs.num_envs, settings_for(cfg, game, train=True),
                                seed=seed, num_threads=torch_threads)
        # A single-game expert trains from this initialisation: seed it, or the run is not
        # reproducible (a Ray worker's global RNG state is not a fresh process's).
        torch.manual_seed(seed)
        model = make_model(cfg, shape)
        self.finetuner = PPOFineTuner(model, self.env, cfg.ppo, cfg.finetune, game, game_id,
                                      device=device, seed=seed, **learner_options(cfg))

    def weights(self) -> dict[str, torch.Tensor]:
        """The network's parameters now (after the last phase)."""
        return state_dict_cpu(self.finetuner.model)

    def env_steps(self) -> int:
        return self.finetuner.env_steps

    def ping(self) -> str:
        return self.game
