"""A config's network: the model shape every game of a suite shares, the model built from
it, the ``model`` keys a learner takes, and CPU copies of weights and optimizer states
(what is shipped between processes and written to checkpoints)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from byot_ray.config import Config
from byot_ray.envs import env_spec, settings_for
from byot_ray.learning.models import ActorCritic, build_model


@dataclass(frozen=True)
class ModelShape:
    """What fixes the student's architecture; identical for every game of a suite."""

    obs_shape: tuple[int, int, int]
    num_actions: int
    num_games: int

    @classmethod
    def for_games(cls, cfg: Config, games: list[str]) -> "ModelShape":
        specs = [env_spec(g, settings_for(cfg, g, train=True)) for g in games]
        shapes = {(s.obs_shape, s.num_actions) for s in specs}
        if len(shapes) != 1:
            raise ValueError(f"games {games} do not share one observation/action space: {shapes}; "
                             "a single multi-game network needs them equal")
        (obs_shape, num_actions), = shapes
        return cls(tuple(obs_shape), int(num_actions), len(games))


def make_model(cfg: Config, shape: ModelShape) -> ActorCritic:
    return build_model(cfg.model.kind, shape.obs_shape, shape.num_actions,
                       num_games=shape.num_games, game_conditioning=cfg.model.game_conditioning)


def learner_options(cfg: Config) -> dict:
    """The ``model`` keys every learner (PPOFineTuner, PolicyDistiller, MultiTaskPPOLearner)
    takes as keyword arguments: its arithmetic, not the network."""
    return {"precision": cfg.model.precision, "fused_adam": cfg.model.fused_adam, "compile": cfg.model.compile}


def state_dict_cpu(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


def to_cpu(obj):
    """Tensors inside nested dicts/lists moved to CPU (optimizer states, for checkpoints)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_cpu(v) for v in obj]
    return obj


__all__ = ["ModelShape", "make_model", "learner_options", "state_dict_cpu", "to_cpu"]
