"""Uniform-random policy scores on MinAtar (the "random" reference for the ENS).

Plays the uniform-random policy over MinAtar's full 6-action set with the minatar
package defaults (sticky_action_prob=0.1, difficulty_ramping=True), using
``minatar.Environment`` directly, for each game, and merges a "random" section into
``byot_ray/data/minatar_reference.json`` (other keys, e.g. "expert", are kept):

    {"random": {game: {"score": mean return, "mean": same, "std", "stderr", "episodes",
                       "min", "max", "mean_length", "seed", "wall_s",
                       "sticky_action_prob", "difficulty_ramping", "num_actions"}},
     "commands": {"random": "<command line>"},
     "machine": {"random": "<machine description>"}, ...}

Usage:
    .venv/bin/python benchmarks/minatar_random.py [--episodes 2000] [--seed 0]
        [--time-cap 45] [--games asterix breakout ...] [--out PATH] [--dry-run]
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "byot_ray" / "data" / "minatar_reference.json"
GAMES = ("asterix", "breakout", "freeway", "seaquest", "space_invaders")
NUM_ACTIONS = 6  # MinAtar's full action set


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import minatar
        from importlib.metadata import version
        mv = version("minatar")
    except Exception:  # pragma: no cover
        mv = "?"
    return (f"{platform.node()} | {cpu} | {os.cpu_count()} cpus | "
            f"{platform.system()} {platform.release()} | python {platform.python_version()} | "
            f"numpy {np.__version__} | minatar {mv}")


def run_game(game: str, episodes: int, seed: int, time_cap: float,
             max_steps: int | None = None) -> dict:
    """Play ``episodes`` episodes (or until ``time_cap`` seconds) of uniform-random
    actions. The environment (its dynamics and sticky actions share one RandomState)
    is seeded with ``seed``; actions come from an independent generator."""
    logging.getLogger().setLevel(logging.ERROR)  # minatar warns about matplotlib
    import inspect

    from minatar import Environment

    # the package defaults (sticky_action_prob=0.1, difficulty_ramping=True), recorded
    defaults = {k: v.default for k, v in inspect.signature(Environment).parameters.items()
                if v.default is not inspect.Parameter.empty}
    env = Environment(game, **defaults)
    env.seed(seed)
    assert env.num_actions() == NUM_ACTIONS
    action_rng = np.random.default_rng([seed, 1])
    returns, lengths = [], []
    t0 = time.perf_counter()
    while len(returns) < episodes and time.perf_counter() - t0 < time_cap:
        env.reset()
        done, ret, steps = False, 0.0, 0
        while not done:
            reward, done = env.act(int(action_rng.integers(NUM_ACTIONS)))
            ret += float(reward)
            steps += 1
            if max_steps is not None and steps >= max_steps:
                break
        returns.append(ret)
        lengths.append(steps)
    wall = time.perf_counter() - t0
    r = np.asarray(returns, dtype=float)
    n = len(r)
    std = float(r.std(ddof=1)) if n > 1 else 0.0
    return {
        "score": float(r.mean()), "mean": float(r.mean()), "std": std,
        "stderr": std / np.sqrt(n) if n > 1 else 0.0, "episodes": n,
        "min": float(r.min()), "max": float(r.max()),
        "mean_length": float(np.mean(lengths)), "seed": seed,
        "wall_s": round(wall, 3), "time_capped": n < episodes,
        "sticky_action_prob": defaults.get("sticky_action_prob"),
        "difficulty_ramping": defaults.get("difficulty_ramping"),
        "num_actions": NUM_ACTIONS, "policy": "uniform over the full 6-action set",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--games", nargs="+", default=list(GAMES))
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-cap", type=float, default=45.0, help="seconds per game")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--dry-run", action="store_true", help="print, do not write")
    args = ap.parse_args(argv)

    results = {}
    for i, game in enumerate(args.games):
        res = run_game(game, args.episodes, args.seed + i, args.time_cap)
        results[game] = res
        print(f"{game:15s} mean {res['score']:8.4f}  std {res['std']:8.4f}  "
              f"stderr {res['stderr']:.4f}  episodes {res['episodes']}  "
              f"len {res['mean_length']:.1f}  {res['wall_s']:.1f}s", flush=True)

    command = " ".join(shlex.quote(a) for a in
                       [".venv/bin/python", "benchmarks/minatar_random.py", *sys.argv[1:]])
    if args.dry_run:
        return 0
    data = {}
    if args.out.exists():
        with open(args.out) as f:
            data = json.load(f)
    data.setdefault("random", {}).update(results)
    cmds = data.get("commands")
    data["commands"] = cmds if isinstance(cmds, dict) else {}
    data["commands"]["random"] = command
    mach = data.get("machine")
    if not isinstance(mach, dict):
        mach = {} if mach is None else {"other": mach}
    mach["random"] = _machine()
    data["machine"] = mach
    data.setdefault("notes", {})["random"] = (
        "uniform-random policy, minatar.Environment defaults (sticky_action_prob=0.1, "
        "difficulty_ramping=True), undiscounted episode return, full episodes "
        f"(no step cap); measured {time.strftime('%Y-%m-%d')}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=False)
        f.write("\n")
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
