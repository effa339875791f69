"""What every actor shares: a config object, torch threads, the shared model shape, and
the two protocols of stateful actors (a restart must not pass silently; the central
actor's state is what a checkpoint holds). The env settings of a game are the envs'
(``byot_ray.envs.settings_for``)."""

from __future__ import annotations

import abc
import resource
import sys
from dataclasses import dataclass

import torch

from byot_ray.config import Config, config_from_dict
from byot_ray.envs import EnvSpec, env_spec, settings_for  # settings_for: also imported from here by benchmarks
from byot_ray.models import ActorCritic, build_model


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


def actor_setup(cfg_dict: dict, torch_threads: int) -> Config:
    torch.set_num_threads(max(1, int(torch_threads)))
    return config_from_dict(cfg_dict)


class StudentLost(RuntimeError):
    """A stateful actor was restarted by Ray and no longer holds the run's state."""


class StatefulActor:
    """An actor whose state a Ray restart would silently lose (the Distiller's student,
    the multi-game learner, a single-game expert): a restart re-runs ``__init__``, so a
    fresh instance refuses stateful work until ``begin`` (new run) or a restore."""

    live = False

    def begin(self) -> None:
        self.live = True

    def require_live(self) -> None:
        if not self.live:
            raise StudentLost(f"{type(self).__name__} was restarted and lost the student; "
                              "restore it from the last checkpoint")


class CentralActor(StatefulActor, abc.ABC):
    """The one actor that holds a run's learned state (the Distiller's student, the
    multi-game learner, the experts' keeper). The loop checkpoints ``get_state()``,
    restores with ``set_state()`` after a crash, and hands ``weights()`` to the
    evaluator; every central actor is built as ``cls(cfg_dict, shape, seed, torch_threads,
    device, **algorithm.central_kwargs)``."""

    role = "central"  # the actor's name in the Ray dashboard

    @abc.abstractmethod
    def weights(self) -> dict[str, torch.Tensor]:
        """The network the evaluator plays (empty when there is no shared one)."""

    @abc.abstractmethod
    def get_state(self) -> dict:
        """Everything a checkpoint needs to restore this actor."""

    @abc.abstractmethod
    def set_state(self, state: dict) -> None:
        """Load ``get_state()``'s dict (a checkpoint) and become live."""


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


__all__ = ["settings_for", "ModelShape", "make_model", "actor_setup", "state_dict_cpu", "to_cpu",
           "EnvSpec", "StatefulActor", "CentralActor", "StudentLost"]


def peak_rss_mb() -> float:
    """This process's peak resident memory in MiB (``ru_maxrss``: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024
