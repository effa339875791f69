"""What every actor shares: its config object and torch threads, the two protocols of
stateful actors (a restart must not pass silently; the central actor's state is what a
checkpoint holds) and its peak memory. The network an actor builds is
``byot_ray.learning.model_setup``'s; the env settings of a game are the envs'
(``byot_ray.envs.settings_for``)."""

from __future__ import annotations

import abc
import resource
import sys

import torch

from byot_ray.config import Config, config_from_dict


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


__all__ = ["actor_setup", "StatefulActor", "CentralActor", "StudentLost", "peak_rss_mb"]


def peak_rss_mb() -> float:
    """This process's peak resident memory in MiB (``ru_maxrss``: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024
