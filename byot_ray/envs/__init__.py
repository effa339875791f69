"""Environments: EnvPool Atari and MinAtar behind one :class:`VecEnv` interface.

>>> env = make_vec_env("breakout", 8, MinAtarSettings(), seed=0)
>>> obs = env.reset()                      # uint8 [8, 10, 10, 10]
>>> obs, rew, term, trunc = env.step(actions)
>>> env.pop_episodes()                     # [(whole-game unclipped return, length), ...]

See :mod:`byot_ray.envs.base` for the autoreset convention both suites follow.
"""

from __future__ import annotations

from byot_ray.config import AtariSettings, MinAtarSettings

from .base import EnvSpec, VecEnv
from .settings import settings_for
from .suites import SUITES, UnknownGameError, game_kind, resolve_games

__all__ = ["make_vec_env", "env_spec", "settings_for", "resolve_games", "game_kind", "SUITES",
           "UnknownGameError", "EnvSpec", "VecEnv"]

_SETTINGS = {"atari": AtariSettings, "minatar": MinAtarSettings}
_KIND_NAME = {"atari": "an Atari", "minatar": "a MinAtar"}


def _check_settings(game: str, settings) -> str:
    kind = game_kind(game)
    want = _SETTINGS[kind]
    if not isinstance(settings, want):
        raise TypeError(f"{game!r} is {_KIND_NAME[kind]} game and needs {want.__name__}, "
                        f"got {type(settings).__name__}")
    return kind


def make_vec_env(game: str, num_envs: int, settings: AtariSettings | MinAtarSettings,
                 seed: int = 0, num_threads: int = 1) -> VecEnv:
    """``num_envs`` envs of ``game``; ``num_threads`` is EnvPool's (ignored for MinAtar)."""
    if _check_settings(game, settings) == "atari":
        from .atari import AtariVecEnv  # deferred: envpool, only for Atari

        return AtariVecEnv(game, num_envs, settings, seed=seed, num_threads=num_threads)
    from .minatar import MinAtarVecEnv  # deferred like .atari: only the suite played

    return MinAtarVecEnv(game, num_envs, settings, seed=seed)


def env_spec(game: str, settings: AtariSettings | MinAtarSettings) -> EnvSpec:
    """The game's :class:`EnvSpec` without starting an environment."""
    if _check_settings(game, settings) == "atari":
        from .atari import atari_spec  # deferred: envpool, only for Atari

        return atari_spec(game, settings)
    from .minatar import minatar_spec  # deferred like .atari: only the suite played

    return minatar_spec(game, settings)
