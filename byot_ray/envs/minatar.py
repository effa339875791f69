"""MinAtar (Young & Tian 2019) as a :class:`VecEnv`: the CPU-scale suite.

Every game gets the full 6-action set (``minatar.Environment.act`` takes indices into
``n l u r d f`` for every game) and its channels padded with zeros to
``settings.channels`` (10, Seaquest's count), so one network plays all five games.
Autoreset follows the convention in :mod:`byot_ray.envs.base`.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np

from byot_ray.config import MinAtarSettings

from .base import EnvSpec, EpisodeTracker, VecEnv
from .suites import MINATAR_GAMES, UnknownGameError, closest_names

NUM_ACTIONS = 6
GRID = 10


def minatar_spec(game: str, settings: MinAtarSettings) -> EnvSpec:
    if game not in MINATAR_GAMES:
        raise UnknownGameError(f"unknown game {game!r}; closest: {closest_names(game, MINATAR_GAMES)}")
    return EnvSpec(game=game, kind="minatar", obs_shape=(settings.channels, GRID, GRID),
                   num_actions=NUM_ACTIONS, frame_stack=1, channels_per_frame=settings.channels)


def game_module(game: str):
    """MinAtar's module of one game (its ``Env``), loaded from its file alone. ``import
    minatar`` also imports matplotlib and seaborn, with scipy and pandas, for its renderer:
    ~1.5 s and ~80 MB in every process that plays a game (each teacher, the evaluator),
    while the games themselves need numpy alone."""
    name = f"byot_ray.envs._minatar_games.{game}"
    if name not in sys.modules:
        package = importlib.util.find_spec("minatar")  # finds the package, imports nothing
        if package is None or not package.submodule_search_locations:
            raise ImportError("MinAtar is not installed (pip install minatar)")
        path = f"{package.submodule_search_locations[0]}/environments/{game}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[name] = module
    return sys.modules[name]


class StickyGame:
    """One MinAtar game as ``minatar.Environment`` runs it, call for call: with probability
    ``sticky_action_prob`` an action repeats the previous one, drawn from the RNG the game
    itself uses, which ``seed`` replaces (tests/test_envs.py checks it against
    ``minatar.Environment`` step for step)."""

    def __init__(self, game: str, sticky_action_prob: float, difficulty_ramping: bool, seed: int):
        self.env = game_module(game).Env(ramping=difficulty_ramping)
        self.sticky_action_prob = sticky_action_prob
        self.last_action = 0
        self.random = self.env.random = np.random.RandomState(seed)

    def act(self, a: int):
        if self.random.rand() < self.sticky_action_prob:
            a = self.last_action
        self.last_action = a
        return self.env.act(a)

    def state(self) -> np.ndarray:
        return self.env.state()

    def reset(self) -> None:
        self.env.reset()

    def state_shape(self):
        return self.env.state_shape()


class MinAtarVecEnv(VecEnv):
    """``num_envs`` MinAtar games (:class:`StickyGame`) stepped in one Python loop.

    Env ``i`` is seeded with ``seed + i``. Sticky actions and difficulty ramping come from
    ``settings``; an episode is truncated after ``settings.max_episode_steps`` actions.
    The sticky "last action" is cleared at every episode start so episodes do not depend on
    how the previous one ended (MinAtar itself keeps it across resets).
    """

    def __init__(self, game: str, num_envs: int, settings: MinAtarSettings, seed: int = 0):
        self.spec = minatar_spec(game, settings)
        self.num_envs = int(num_envs)
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.max_episode_steps = int(settings.max_episode_steps)
        self._envs = []
        for i in range(self.num_envs):  # the game's RNG is seeded, so reset() below is too
            self._envs.append(StickyGame(game, settings.sticky_action_prob, settings.difficulty_ramping, seed + i))
        self._methods = [(env.act, env.state) for env in self._envs]  # fewer lookups per step
        self._game_channels = self._envs[0].state_shape()[2]
        if self._game_channels > settings.channels:
            raise ValueError(f"MinAtar {game} has {self._game_channels} channels, more than "
                             f"settings.channels={settings.channels}")
        # preallocated per-step scratch; what step() returns is always a fresh array
        n = self.num_envs
        self._frames = np.zeros((n, GRID, GRID, self._game_channels), np.bool_)
        self._reward = np.zeros(n, np.float32)
        self._term = np.zeros(n, np.bool_)
        self._trunc = np.zeros(n, np.bool_)
        self._applied = np.zeros(n, np.bool_)
        self._t = [0] * n  # applied actions in the current episode
        self._needs_reset = [False] * n  # previous step ended this env's episode
        self._episodes = EpisodeTracker(n)
        self._started = False

    def _obs(self) -> np.ndarray:
        obs = np.zeros((self.num_envs,) + self.spec.obs_shape, np.uint8)
        obs[:, : self._game_channels] = self._frames.transpose(0, 3, 1, 2)
        return obs

    def _reset_env(self, i: int) -> None:
        env = self._envs[i]
        env.reset()
        env.last_action = 0
        self._t[i] = 0
        self._needs_reset[i] = False
        self._frames[i] = env.state()

    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            self._reset_env(i)
        self._episodes.reset()
        self._started = True
        return self._obs()

    def step(self, actions: np.ndarray):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        acts = np.asarray(actions, dtype=np.int64).reshape(-1).tolist()
        if len(acts) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} actions, got {len(acts)}")
        if min(acts) < 0 or max(acts) >= NUM_ACTIONS:
            raise ValueError(f"actions must be in [0, {NUM_ACTIONS}), got {acts}")
        reward, term, trunc, applied = self._reward, self._term, self._trunc, self._applied
        frames, t, needs_reset, limit = self._frames, self._t, self._needs_reset, self.max_episode_steps
        for i, (act, state) in enumerate(self._methods):
            if needs_reset[i]:  # next-step autoreset: the action is ignored
                self._reset_env(i)
                reward[i] = 0.0
                term[i] = trunc[i] = applied[i] = False
                continue
            r, done = act(acts[i])
            t[i] += 1
            reward[i] = r
            term[i] = done
            trunc[i] = cut = (not done) and t[i] >= limit
            applied[i] = True
            needs_reset[i] = done or cut
            frames[i] = state()
        self._episodes.update(reward, applied, term | trunc)
        return self._obs(), reward.copy(), term.copy(), trunc.copy()
