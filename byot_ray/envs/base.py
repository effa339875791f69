"""The vectorised-environment interface every suite implements.

AUTORESET CONVENTION (identical for Atari and MinAtar; EnvPool's "next-step" autoreset)
-----------------------------------------------------------------------------------------
* When ``step()`` reports ``terminated[i]`` or ``truncated[i]``, ``obs[i]`` is that
  episode's final observation (the state after the last action), with its reward.
* The NEXT ``step()`` ignores ``actions[i]`` and returns the first observation of the
  new episode with ``reward[i] == 0`` and ``terminated[i] == truncated[i] == False``.
  A learner should therefore mask the transition that starts at a done step.
* ``terminated`` is True when the game (or, with Atari ``episodic_life``, a life) ended;
  ``truncated`` is True when ``max_episode_steps`` applied actions were reached without
  termination (the two are never both True for MinAtar).

What we measured for EnvPool 1.2.5 Atari (tests/test_envs.py re-checks it):
* Truncation and game over: the step after the done step is a fresh reset
  (``info["elapsed_step"] == 0``, every stacked frame equal, lives restored); the action
  passed on it has no effect (identical observations whatever action is sent).
* ``episodic_life=True``: a life loss gives ``terminated=True`` but
  ``info["terminated"] == 0``. The next step is also an "autoreset" step whose action is
  ignored and whose reward is 0, but the emulator is NOT reset: the same game continues
  (EnvPool runs its no-ops / FIRE), ``lives`` stays at the decreased count,
  ``elapsed_step`` does not advance, and the frame stack is not cleared (the new frame is
  pushed onto the old stack). Only game over (``info["terminated"] == 1``, or lives
  reaching 0) or truncation resets the game.
* ``info["reward"]`` is the unclipped game reward (e.g. 5..30 in SpaceInvaders while the
  clipped training reward is 1); ``info["elapsed_step"]`` counts applied actions in the
  current game, across lives.
* With ``batch_size == num_envs`` (sync mode) results come back in env-id order.

``pop_episodes()`` reports whole games: unclipped return summed across lives, and the
length in applied actions (autoreset steps, whose action is ignored, are not counted).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Literal

import numpy as np


@dataclass(frozen=True)
class EnvSpec:
    """What a network and a data pipeline need to know about one game's observations.

    ``obs_shape`` is ``(C, H, W)`` with ``C = frame_stack * channels_per_frame``. Frames
    are stacked oldest first along the channel axis: ``obs[-channels_per_frame:]`` is the
    newest frame, and for a step that is not an autoreset,
    ``obs_t[:-channels_per_frame] == obs_{t-1}[channels_per_frame:]`` (verified for
    EnvPool, gray and RGB; also holds across an episodic-life life loss). So a trajectory
    can be shipped as one new frame per step and the stack rebuilt on arrival.
    """

    game: str
    kind: Literal["atari", "minatar"]
    obs_shape: tuple[int, int, int]
    num_actions: int
    frame_stack: int  # frames stacked on the channel axis: Atari stack_num, MinAtar 1
    channels_per_frame: int  # Atari 1 (gray) or 3 (RGB); MinAtar settings.channels

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        """Shape of one frame, ``(channels_per_frame, H, W)``."""
        return (self.channels_per_frame, self.obs_shape[1], self.obs_shape[2])


class VecEnv(abc.ABC):
    """``num_envs`` copies of one game stepped together; see the module doc for autoreset.

    Arrays returned by ``reset``/``step`` are owned by the caller: the env never writes to
    them afterwards.
    """

    spec: EnvSpec
    num_envs: int
    max_episode_steps: int  # applied actions after which a game is truncated (its own limit)

    @abc.abstractmethod
    def reset(self) -> np.ndarray:
        """Start new games in every env; uint8 ``[N, C, H, W]``."""

    @abc.abstractmethod
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(obs uint8 [N,C,H,W], reward float32 [N], terminated bool [N], truncated bool [N])``.

        ``reward`` is the training reward (clipped when the settings say so).
        """

    def pop_episodes(self) -> list[tuple[float, int]]:
        """Whole games finished since the last call: ``(unclipped return, length)``."""
        return self._episodes.pop()

    def close(self) -> None:
        pass

    def __enter__(self) -> "VecEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(game={self.spec.game!r}, num_envs={self.num_envs})"


class EpisodeTracker:
    """Per-env running whole-game return and length, vectorised over envs."""

    def __init__(self, num_envs: int):
        self.returns = np.zeros(num_envs, np.float64)
        self.lengths = np.zeros(num_envs, np.int64)
        self.finished: list[tuple[float, int]] = []

    def reset(self) -> None:
        self.returns[:] = 0.0
        self.lengths[:] = 0

    def update(self, rewards: np.ndarray, applied: np.ndarray, game_over: np.ndarray) -> None:
        """Add one step: ``rewards`` unclipped, ``applied`` where the action was used,
        ``game_over`` where the whole game ended on this step."""
        self.returns += rewards
        self.lengths += applied
        if game_over.any():
            for i in np.flatnonzero(game_over):
                self.finished.append((float(self.returns[i]), int(self.lengths[i])))
            self.returns[game_over] = 0.0
            self.lengths[game_over] = 0

    def pop(self) -> list[tuple[float, int]]:
        out, self.finished = self.finished, []
        return out
