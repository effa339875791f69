"""Uniform-random policy scores on MinAtar (the "random" reference for the ENS).

Plays a uniform-random policy over MinAtar's full 6-action set through the library's own
environments and evaluation protocol (``byot_ray.learning.evaluation.evaluate_policy``: whole
games, each env its even share, no step cap), on the evaluation settings of ``--config``
(default configs/minatar5.yaml: sticky actions 0.1, difficulty ramping), and merges a
"random" section into ``byot_ray/data/minatar_reference.json`` (other sections kept):

    {"random": {game: {"score", "std", "stderr", "ci_low", "ci_high", "episodes",
                       "min", "max", "mean_length", "truncated", "seed", "wall_s", ...}},
     "commands": {"random": "<command line>"}, "machine": {"random": "<machine>"}, ...}

    python benchmarks/minatar_random.py [--episodes 2000] [--seed 0] [--games ...] [--out PATH]

The envs are seeded as a run's evaluation envs of run seed ``--seed``
(``byot_ray.seeding.eval_seed``), so the reference is reproducible.
"""
from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_info  # noqa: E402

DEFAULT_OUT = REPO / "byot_ray" / "data" / "minatar_reference.json"
GAMES = ("asterix", "breakout", "freeway", "seaquest", "space_invaders")


def uniform_policy(num_actions: int):
    """A policy module with equal logits for every action (sampled, so uniform)."""
    import torch

    class Uniform(torch.nn.Module):
        def forward(self, obs, game_ids):
            return torch.zeros(obs.shape[0], num_actions), torch.zeros(obs.shape[0])

    return Uniform()


def run_game(game: str, game_index: int, episodes: int, num_envs: int, seed: int, config: str) -> dict:
    """``episodes`` whole games of uniform-random actions on ``game``'s evaluation settings."""
    logging.getLogger().setLevel(logging.ERROR)  # minatar warns about matplotlib
    from byot_ray.config import load_config
    from byot_ray.envs import make_vec_env, settings_for
    from byot_ray.learning.evaluation import evaluate_policy, score_summary
    from byot_ray.seeding import eval_seed

    cfg = load_config(config, [f"seed={seed}"])
    settings = settings_for(cfg, game, train=False)
    t0 = time.perf_counter()
    with make_vec_env(game, num_envs, settings, seed=eval_seed(seed, game_index)) as env:
        played = evaluate_policy(uniform_policy(env.spec.num_actions), env, episodes,
                                 greedy=False, seed=seed)
    wall = time.perf_counter() - t0
    r = played.scores
    summary = score_summary(r)
    return {
        "score": summary["score"], "std": float(r.std(ddof=1)),
        "stderr": float(r.std(ddof=1)) / np.sqrt(len(r)),
        "ci_low": summary["ci_low"], "ci_high": summary["ci_high"], "episodes": len(played),
        "min": float(r.min()), "max": float(r.max()),
        "mean_length": float(played.lengths.mean()), "truncated": int(played.truncated.sum()),
        "seed": seed, "env_seed": eval_seed(seed, game_index), "num_envs": num_envs,
        "wall_s": round(wall, 3), "sticky_action_prob": settings.sticky_action_prob,
        "difficulty_ramping": settings.difficulty_ramping,
        "max_episode_steps": settings.max_episode_steps,
        "num_actions": env.spec.num_actions, "policy": "uniform over the full 6-action set",
        "protocol": "byot_ray.learning.evaluation.evaluate_policy (whole games, even share per env)",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--games", nargs="+", default=list(GAMES))
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=str(REPO / "configs" / "minatar5.yaml"))
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--dry-run", action="store_true", help="print, do not write")
    args = ap.parse_args(argv)

    results = {}
    for game in args.games:
        res = run_game(game, GAMES.index(game) if game in GAMES else len(GAMES), args.episodes,
                       args.num_envs, args.seed, args.config)
        results[game] = res
        print(f"{game:15s} mean {res['score']:8.4f}  95% CI [{res['ci_low']:.4f}, {res['ci_high']:.4f}]  "
              f"episodes {res['episodes']}  len {res['mean_length']:.1f}  {res['wall_s']:.1f}s", flush=True)
    if args.dry_run:
        return 0
    command = "python benchmarks/minatar_random.py" + (" " + shlex.join(sys.argv[1:] if argv is None else argv)
                                                        if (sys.argv[1:] if argv is None else argv) else "")
    data = json.loads(args.out.read_text()) if args.out.exists() else {}
    data.setdefault("random", {}).update(results)
    data.setdefault("commands", {})["random"] = command
    data.setdefault("machine", {})["random"] = machine_info(("numpy", "minatar"))
    data.setdefault("notes", {})["random"] = (
        "uniform-random policy through byot_ray's MinAtar env and evaluation protocol (whole games, "
        "each env its even share, capped only by envs.minatar.max_episode_steps), evaluation settings "
        f"of {Path(args.config).name}; measured {time.strftime('%Y-%m-%d')}")
    write_json(args.out, data, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
