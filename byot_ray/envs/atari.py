"""EnvPool Atari as a :class:`VecEnv` (paper Appendix B, Table III).

EnvPool already implements the convention of :mod:`byot_ray.envs.base` (next-step
autoreset, oldest-first frame stack), so this is a thin layer that fixes dtypes, keeps
results in env order, and turns ``info`` into whole-game episode statistics.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from byot_ray.config import AtariSettings

from .base import EnvSpec, EpisodeTracker, VecEnv
from .suites import UnknownGameError, closest_names, atari_games


def _task_id(game: str) -> str:
    if game not in atari_games():
        raise UnknownGameError(f"unknown game {game!r}; closest: {closest_names(game, atari_games())}")
    return f"{game}-v5"


def atari_spec(game: str, settings: AtariSettings) -> EnvSpec:
    """Built from EnvPool's spec (no emulator is started)."""
    import envpool  # deferred: optional (Atari only); MinAtar runs without it

    sp = envpool.make_spec(_task_id(game), **asdict(settings))
    c, h, w = sp.observation_space.shape
    return EnvSpec(game=game, kind="atari", obs_shape=(c, h, w),
                   num_actions=int(sp.action_space.n), frame_stack=settings.stack_num,
                   channels_per_frame=c // settings.stack_num)


class AtariVecEnv(VecEnv):
    """``envpool.make(f"{game}-v5", env_type="gymnasium", ...)`` in sync mode.

    ``num_threads`` bounds EnvPool's worker threads (EnvPool's default is one per core,
    which oversubscribes a machine that runs several of these side by side).
    """

    def __init__(self, game: str, num_envs: int, settings: AtariSettings, seed: int = 0,
                 num_threads: int = 1):
        import envpool  # deferred, as in atari_spec

        self.spec = atari_spec(game, settings)
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(settings.max_episode_steps)
        self._env = envpool.make(_task_id(game), env_type="gymnasium", num_envs=self.num_envs,
                                 batch_size=self.num_envs, seed=int(seed),
                                 num_threads=int(num_threads), **asdict(settings))
        self._env_ids = np.arange(self.num_envs)
        self._prev_done = np.zeros(self.num_envs, np.bool_)
        self._episodes = EpisodeTracker(self.num_envs)
        self._started = False

    def _in_order(self, info: dict, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        # Sync mode returns env-id order (measured); reorder defensively if it ever does not.
        ids = info["env_id"]
        if np.array_equal(ids, self._env_ids):
            return arrays
        order = np.argsort(ids)
        return tuple(a[order] for a in arrays)

    def reset(self) -> np.ndarray:
        obs, info = self._env.reset()
        (obs,) = self._in_order(info, obs)
        self._prev_done[:] = False
        self._episodes.reset()
        self._started = True
        return obs  # a fresh array from EnvPool: never written again

    def step(self, actions: np.ndarray):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, dtype=np.int32).reshape(-1)
        if actions.shape[0] != self.num_envs:
            raise ValueError(f"expected {self.num_envs} actions, got {actions.shape[0]}")
        obs, reward, term, trunc, info = self._env.step(actions)
        obs, reward, term, trunc, raw_reward, game_over = self._in_order(
            info, obs, reward, term, trunc, info["reward"], info["terminated"])
        term = term.astype(np.bool_)
        trunc = trunc.astype(np.bool_)
        # A game ends at true game over or truncation; with episodic_life a life loss
        # (term=True, info["terminated"]=0) only ends a training episode.
        self._episodes.update(raw_reward, ~self._prev_done, game_over.astype(np.bool_) | trunc)
        self._prev_done = term | trunc
        return obs, reward.astype(np.float32, copy=False), term, trunc

    def close(self) -> None:
        close = getattr(self._env, "close", None)
        if close is not None:
            close()
