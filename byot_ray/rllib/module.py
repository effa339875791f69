"""Our actor-critic (``byot_ray.learning.models``) as an RLlib RLModule (new API stack), so RLlib's
PPO can train exactly the network byot_ray trains: the throughput benchmark compares the
two on equal terms, and a module trained by RLlib maps observations to (logits, values)
the way a byot_ray teacher does.

    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    spec = RLModuleSpec(module_class=ActorCriticRLModule, model_config={"kind": "nature_cnn"})
    PPOConfig()...rl_module(rl_module_spec=spec)

Observations are our env's own frames (``[C, H, W]``, uint8 for Atari): the network scales
them itself, so no connector converts or transposes them.
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule

from byot_ray.learning.models import build_model


class ActorCriticRLModule(TorchRLModule, ValueFunctionAPI):
    """``model_config``: ``kind`` (a ``byot_ray.learning.models.KINDS`` name or ``auto``, default
    ``auto``). One game, no game conditioning: RLlib trains a single-game expert."""

    def setup(self):
        kind = (self.model_config or {}).get("kind", "auto")
        self.net = build_model(kind, tuple(self.observation_space.shape), int(self.action_space.n))

    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        logits, _ = self.net(batch[Columns.OBS])
        return {Columns.ACTION_DIST_INPUTS: logits}

    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        h = self.net.features(batch[Columns.OBS])  # shared by the policy and compute_values
        return {Columns.ACTION_DIST_INPUTS: self.net.policy_from_features(h), Columns.EMBEDDINGS: h}

    def compute_values(self, batch: dict[str, Any], embeddings: Any | None = None) -> torch.Tensor:
        if embeddings is None:
            embeddings = self.net.features(batch[Columns.OBS])
        return self.net.value_from_features(embeddings)
