"""Evaluate a policy on one game: greedy actions, whole games, true scores (paper App. B).

The protocol (SPEC.md, "Environments"):

* ``episodes`` games per title, split evenly over the N envs: env ``i`` plays the first
  ``episodes // N`` (+1 for ``i < episodes % N``) games it starts, each a whole game from
  reset. An env that has played its share keeps being stepped (a vector env steps all
  its envs) but nothing more of it is counted, so long games weigh as much as short ones.
* A game ends only at game over or at the env's own episode limit (27,000 agent steps on
  Atari, ``envs.minatar.max_episode_steps`` on MinAtar); a game cut by that limit is a
  finished game at the score it had. Nothing else cuts a game short: no unfinished game
  is ever counted.
* The evaluation settings have no reward clipping and no episodic life (Table III), so a
  step's reward is the game's score and an episode is a whole game.

Every game needs at most ``max_episode_steps`` steps plus one autoreset step, so an
evaluation that has not finished after ``share x (max_episode_steps + 1)`` steps is an env
that does not honour its own limit: that raises :class:`EvaluationError` instead of
counting partial games.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from byot_ray.config import load_config
from byot_ray.envs import VecEnv, env_spec, make_vec_env, resolve_games, settings_for
from byot_ray.learning.checkpoint import load_checkpoint
from byot_ray.learning.model_setup import ModelShape, make_model
from byot_ray.learning.teachers import load_teacher
from byot_ray.seeding import eval_seed


class EvaluationError(RuntimeError):
    """An evaluation that cannot give whole-game scores (an env that never ends a game)."""


@dataclass(frozen=True)
class EvalEpisodes:
    """The counted games, env-major round robin: game k of every env, then game k+1.

    ``lengths`` are agent steps; ``truncated`` marks games ended by the env's episode limit
    rather than by game over."""

    scores: np.ndarray  # float64 [episodes]
    lengths: np.ndarray  # int64 [episodes]
    truncated: np.ndarray  # bool [episodes]

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def episode_shares(episodes: int, num_envs: int) -> list[int]:
    """How many games each env plays: ``episodes`` split as evenly as possible."""
    if episodes < 1 or num_envs < 1:
        raise ValueError(f"episodes and num_envs must be >= 1, got {episodes} and {num_envs}")
    base, extra = divmod(episodes, num_envs)
    return [base + (i < extra) for i in range(num_envs)]


def step_bound(shares: list[int], max_episode_steps: int) -> int:
    """Vector steps after which every env has surely played its share: each game takes at
    most ``max_episode_steps`` steps plus the autoreset step before the next one."""
    return max(shares) * (int(max_episode_steps) + 1)


@torch.no_grad()
def evaluate_policy(model: nn.Module, env: VecEnv, episodes: int, game_id: int = 0,
                    greedy: bool = True, seed: int = 0,
                    device: str | torch.device = "cpu") -> EvalEpisodes:
    """Plays exactly ``episodes`` whole games of ``env`` (see the module doc) and returns
    their scores. ``seed`` drives the action sampling when ``greedy`` is False."""
    n = env.num_envs
    shares = episode_shares(episodes, n)
    bound = step_bound(shares, env.max_episode_steps)
    games: list[list[tuple[float, int, bool]]] = [[] for _ in range(n)]
    running = np.zeros(n, dtype=np.float64)
    length = np.zeros(n, dtype=np.int64)
    autoreset = np.zeros(n, dtype=np.bool_)  # this step's action is ignored: a new game starts
    generator = torch.Generator().manual_seed(seed)
    ids = torch.full((n,), game_id, dtype=torch.long, device=device)
    obs = env.reset()
    model.eval()
    for _ in range(bound):
        logits, _ = model(torch.from_numpy(obs).to(device), ids)
        if greedy:
            actions = logits.argmax(-1).cpu()
        else:
            actions = torch.multinomial(torch.softmax(logits.float().cpu(), -1), 1,
                                        generator=generator).squeeze(1)
        obs, reward, terminated, truncated = env.step(actions.numpy())
        running += reward
        length += ~autoreset
        done = terminated | truncated
        for i in np.flatnonzero(done):
            if len(games[i]) < shares[i]:
                games[i].append((float(running[i]), int(length[i]), bool(truncated[i])))
        running[done] = 0.0
        length[done] = 0
        autoreset = done
        if all(len(g) == s for g, s in zip(games, shares)):
            break
    else:
        missing = sum(s - len(g) for g, s in zip(games, shares))
        raise EvaluationError(
            f"{env!r}: {missing} of {episodes} games unfinished after {bound:,} steps, although "
            f"every game ends within max_episode_steps={env.max_episode_steps:,}: the env does "
            "not honour its episode limit (no partial game is counted)")
    order = [games[i][k] for k in range(max(shares)) for i in range(n) if k < shares[i]]
    return EvalEpisodes(scores=np.array([g[0] for g in order], dtype=np.float64),
                        lengths=np.array([g[1] for g in order], dtype=np.int64),
                        truncated=np.array([g[2] for g in order], dtype=np.bool_))


@torch.no_grad()
def visited_states(model: nn.Module, env: VecEnv, steps: int, game_id: int = 0, greedy: bool = True,
                   seed: int = 0) -> torch.Tensor:
    """The observations ``model`` meets in ``steps`` vector steps of ``env`` (every env's,
    from reset, games continuing through autoresets), acting greedily or sampling: which
    states a policy's own play reaches, e.g. to compare two policies where it matters."""
    generator = torch.Generator().manual_seed(seed)
    ids = torch.full((env.num_envs,), game_id, dtype=torch.long)
    obs, seen = env.reset(), []
    model.eval()
    for _ in range(steps):
        x = torch.from_numpy(obs)
        seen.append(x.clone())
        logits, _ = model(x, ids)
        actions = logits.argmax(-1) if greedy else torch.multinomial(
            torch.softmax(logits.float(), -1), 1, generator=generator).squeeze(1)
        obs, *_ = env.step(actions.numpy())
    return torch.cat(seen)


def score_summary(scores: np.ndarray, confidence: float = 0.95) -> dict[str, float]:
    """Mean, std and the Student-t confidence interval of the mean over episodes.

    With one episode the interval is undefined: ``ci_low``/``ci_high`` are NaN."""
    from scipy import stats  # deferred: 2.6 s to import (measured), only where a spread is measured

    x = np.asarray(scores, dtype=np.float64)
    n = len(x)
    if n == 0:
        raise ValueError("no episode scores")
    mean = float(x.mean())
    if n < 2:
        return {"score": mean, "std": 0.0, "ci_low": float("nan"), "ci_high": float("nan")}
    sem = float(x.std(ddof=1)) / np.sqrt(n)
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sem
    return {"score": mean, "std": float(x.std()), "ci_low": mean - half, "ci_high": mean + half}


# --------------------------------------------------------------------------- a run's policies


def evaluate_game(cfg, game: str, game_id: int, policy: nn.Module, seed: int, episodes: int,
                  greedy: bool | None = None) -> EvalEpisodes:
    """``episodes`` whole games of ``game`` by the protocol, on the run's evaluation settings
    and the evaluation seeds of run seed ``seed``: what the run's evaluator plays. The first
    games of each env are those of an evaluation with fewer episodes, so more episodes extend
    it. ``greedy`` None: ``cfg.eval.greedy``."""
    with make_vec_env(game, cfg.envs.eval_num_envs, settings_for(cfg, game, train=False),
                      seed=eval_seed(seed, game_id)) as env:
        return evaluate_policy(policy, env, episodes, game_id=game_id,
                               greedy=cfg.eval.greedy if greedy is None else greedy, seed=seed)


def evaluate_games(cfg, games: list[str], policies: dict, seed: int, episodes: int,
                   greedy: bool | None = None, workers: int = 1) -> dict[str, dict]:
    """:func:`evaluate_game` for every game (``policies``: game -> policy): {game: score
    summary + episodes}.

    ``workers`` > 1 plays that many games at once, each in its own process with this
    process's torch threads: the same scores to the last digit (a game's are a function
    of its policy and seeds alone), in less wall time where cores are idle."""
    workers = min(int(workers), len(games))
    if workers <= 1:
        return {g: _evaluate_one(cfg, g, gid, policies[g], seed, episodes, greedy) for gid, g in enumerate(games)}

    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=torch.set_num_threads, initargs=(torch.get_num_threads(),)) as pool:
        futures = {g: pool.submit(_evaluate_one, cfg, g, gid, policies[g], seed, episodes, greedy)
                   for gid, g in enumerate(games)}
        return {g: f.result() for g, f in futures.items()}


def _evaluate_one(cfg, game: str, game_id: int, policy: nn.Module, seed: int, episodes: int,
                  greedy: bool | None) -> dict:
    played = evaluate_game(cfg, game, game_id, policy, seed, episodes, greedy)
    return {**score_summary(played.scores), "episodes": len(played)}


def free_cores() -> int:
    """The cores this process may run on: how many games ``evaluate_games`` plays at once
    in a benchmark that has the machine to itself."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def expert_policies(cfg, games: list[str], experts_dir) -> dict:
    """{game: expert} from a folder of ``<game>/latest.pt`` (``algo=ppo_experts``' export),
    each checked against its game's training settings."""
    return {g: load_teacher(str(Path(experts_dir) / g / "latest.pt"), g, env_spec(g, settings_for(cfg, g, train=True)),
                            cfg.model.kind) for g in games}


def run_policies(run_dir) -> tuple:
    """``(cfg, games, {game: policy})`` of a finished run folder: its final student (one
    network for every game), or for ``algo=ppo_experts`` each game's exported expert."""
    run_dir = Path(run_dir)
    cfg = load_config(run_dir / "config.yaml")
    games = resolve_games(cfg.suite, cfg.games)
    if cfg.algo == "ppo_experts":
        return cfg, games, expert_policies(cfg, games, run_dir / "experts")
    model = make_model(cfg, ModelShape.for_games(cfg, games))
    model.load_state_dict(load_checkpoint(run_dir / "latest.pt")["student"])
    return cfg, games, {g: model for g in games}
