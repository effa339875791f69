"""Any RLlib RLModule with a discrete action space and a value function as a byot_ray
teacher: a torch module mapping our uint8 observations to ``(logits, values)``, the pair
a byot_ray teacher gives (``byot_ray.learning.teachers`` loads it for an ``rllib:<dir>``
source). It imports RLlib, not Ray's runtime: nothing here starts or joins a cluster.

    teacher = RLlibTeacher.from_checkpoint(path).eval()
    logits, values = teacher(obs_uint8)          # float32 [B, A], float32 [B]
"""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import torch
from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_LEARNER_GROUP, COMPONENT_RL_MODULE, DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.utils.checkpoints import Checkpointable

from byot_ray.learning.checkpoint import CheckpointError


def module_checkpoint(algo_checkpoint: str | os.PathLike) -> str:
    """Where an RLlib algorithm checkpoint keeps its learner's RLModule."""
    return str(Path(algo_checkpoint) / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER
               / COMPONENT_RL_MODULE / DEFAULT_MODULE_ID)


class RLlibTeacher(torch.nn.Module):
    """Any RLModule with a discrete action space and a value function as a byot_ray teacher:
    observations as the module saw them in training (our uint8 ``[B, C, H, W]``) to
    ``(logits float32 [B, A], values float32 [B])``.

    Outputs come from ``forward_train`` and ``compute_values`` on its embeddings, the pair
    RLlib's PPO learner trains on (``forward_inference`` for an inference-only module)."""

    def __init__(self, module: RLModule):
        super().__init__()
        missing = []
        if not isinstance(module.action_space, gym.spaces.Discrete):
            missing.append(f"a discrete action space (has {module.action_space})")
        if not isinstance(module, ValueFunctionAPI):
            missing.append("a value function (ValueFunctionAPI.compute_values)")
        if missing:
            raise TypeError(f"{type(module).__name__} cannot be a teacher: it lacks {' and '.join(missing)}")
        self.module = module
        self.obs_shape = tuple(module.observation_space.shape)
        self.num_actions = int(module.action_space.n)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike) -> "RLlibTeacher":
        """Load an RLModule checkpoint (the path ``train_rllib_expert`` returns)."""
        name = Checkpointable.CLASS_AND_CTOR_ARGS_FILE_NAME
        if not (Path(path) / name).is_file():
            raise CheckpointError(f"{path}: not an RLModule checkpoint (no {name} in it)")
        try:
            module = RLModule.from_checkpoint(Path(path).resolve())
        except ValueError:  # a checkpoint of something else, e.g. a whole Algorithm
            inner = Path(module_checkpoint(path))
            hint = f"; its RLModule is {inner}" if (inner / name).is_file() else ""
            raise CheckpointError(f"{path}: not an RLModule checkpoint{hint}") from None
        return cls(module)

    def forward(self, obs: torch.Tensor, game_ids: torch.Tensor | None = None):
        """``game_ids`` is accepted for the teacher interface and unused (one game)."""
        param = next(self.module.parameters(), None)
        batch = {Columns.OBS: obs if param is None else obs.to(param.device)}
        out = (self.module.forward_inference(batch) if self.module.inference_only
               else self.module.forward_train(batch))
        values = self.module.compute_values(batch, embeddings=out.get(Columns.EMBEDDINGS))
        return out[Columns.ACTION_DIST_INPUTS].float(), values.reshape(-1).float()
