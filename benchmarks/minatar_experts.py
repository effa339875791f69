"""Single-game PPO experts on MinAtar: the reference that defines the expert-normalised
score (ENS = (score - random) / (expert - random)).

Each game gets its own PPOFineTuner (the same PPO as BYOT's teachers, configs/minatar5.yaml
settings) trained for ``--budget`` env steps, then evaluated like the student: greedy,
evaluation settings, ``--episodes`` episodes. Results go to the "expert" section of
``byot_ray/data/minatar_reference.json``; weights to ``--out`` (one checkpoint per game,
loadable as offline-BYOT experts).

    python benchmarks/minatar_experts.py --budget 1000000 --workers 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
REFERENCE = ROOT / "byot_ray" / "data" / "minatar_reference.json"


def train_expert(args: tuple) -> dict:
    game, budget, episodes, seed, config, out = args
    import torch

    torch.set_num_threads(1)
    from byot_ray.config import load_config
    from byot_ray.envs import make_vec_env
    from byot_ray.evaluation import evaluate_policy
    from byot_ray.models import build_model
    from byot_ray.ppo import PPOFineTuner
    from byot_ray.runtime.checkpoint import rng_state, save_checkpoint
    from byot_ray.runtime.common import settings_for

    cfg = load_config(config)
    torch.manual_seed(seed)
    env = make_vec_env(game, cfg.envs.num_envs, settings_for(cfg, game, True), seed=seed)
    model = build_model(cfg.model.kind, env.spec.obs_shape, env.spec.num_actions)
    tuner = PPOFineTuner(model, env, cfg.ppo, cfg.finetune, game, 0, seed=seed)
    per_update = cfg.ppo.horizon * cfg.envs.num_envs
    t0 = time.perf_counter()
    curve = []
    while tuner.env_steps < budget:
        r = tuner.run(updates=min(cfg.finetune.updates, -(-(budget - tuner.env_steps) // per_update)))
        curve.append([tuner.env_steps, r.metrics.get("train_return")])
    train_s = time.perf_counter() - t0
    eval_env = make_vec_env(game, cfg.envs.eval_num_envs, settings_for(cfg, game, False), seed=seed + 10_000)
    scores = evaluate_policy(model, eval_env, episodes, max_steps=cfg.eval.max_steps * 4, seed=seed)
    if out:
        save_checkpoint(Path(out) / game, {
            "student": model.state_dict(), "optimizer": tuner.optimizer.state_dict(),
            "iteration": len(curve), "env_steps_per_game": tuner.env_steps, "rng": rng_state(),
            "run_state": json.dumps({"iteration": len(curve), "env_steps_per_game": tuner.env_steps}),
            "game": game})
    return {"game": game, "score": float(scores.mean()), "std": float(scores.std()),
            "stderr": float(scores.std() / max(1, len(scores)) ** 0.5), "episodes": int(len(scores)),
            "env_steps": int(tuner.env_steps), "seed": seed, "train_s": round(train_s, 1),
            "train_curve": curve}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=1_000_000, help="env steps per game")
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--config", default=str(ROOT / "configs" / "minatar5.yaml"))
    p.add_argument("--games", nargs="*", default=["asterix", "breakout", "freeway", "seaquest", "space_invaders"])
    p.add_argument("--out", default=str(ROOT / "runs" / "minatar_experts"), help="where expert weights go")
    p.add_argument("--no-write", action="store_true", help="do not update minatar_reference.json")
    a = p.parse_args()
    jobs = [(g, a.budget, a.episodes, a.seed, a.config, a.out) for g in a.games]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(a.workers) as pool:
        results = pool.map(train_expert, jobs, chunksize=1)
    for r in results:
        print(f"{r['game']:<16} {r['score']:8.2f} +- {r['stderr']:.2f}  ({r['env_steps']:,} steps, {r['train_s']}s)")
    if a.no_write:
        return
    ref = json.loads(REFERENCE.read_text()) if REFERENCE.exists() else {}
    ref["expert"] = {r["game"]: {k: v for k, v in r.items() if k != "game"} for r in results}
    ref.setdefault("commands", {})["expert"] = "python " + " ".join(sys.argv)
    ref.setdefault("machine", {})["expert"] = {
        "cpu": platform.processor() or platform.machine(), "cores": mp.cpu_count(),
        "python": platform.python_version(), "date": datetime.now(timezone.utc).isoformat(),
        "wall_s": round(time.perf_counter() - t0, 1),
        "budget_per_game": a.budget, "config": Path(a.config).name}
    REFERENCE.write_text(json.dumps(ref, indent=2) + "\n")
    print(f"wrote the expert section of {REFERENCE}")


if __name__ == "__main__":
    main()
