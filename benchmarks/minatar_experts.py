"""Single-game PPO experts on MinAtar: the reference that defines the expert-normalised
score (ENS = (score - random) / (expert - random)).

One ``algo=ppo_experts`` run of ``--config`` (default configs/minatar5.yaml): every game's
own PPO agent trains for ``--budget`` env steps (rounded up to whole iterations), then
the run's evaluator plays each expert greedily on the evaluation settings,
``--episodes`` episodes. Per-game results go to the "expert" section of
``--reference`` (default ``byot_ray/data/minatar_reference.json``); the expert weights
stay in the run folder (``<work>/runs/.../experts/<game>/latest.pt``, loadable as
offline-BYOT experts).

    python benchmarks/minatar_experts.py --budget 1000000
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
REFERENCE = ROOT / "byot_ray" / "data" / "minatar_reference.json"
GAMES = ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]


def train_experts(a: argparse.Namespace, work: Path) -> dict[str, dict]:
    """The run, through the library; returns the per-game entries of the reference."""
    import mlflow

    from byot_ray.algorithms.loop import train
    from byot_ray.config import load_config

    cfg = load_config(a.config, [
        "algo=ppo_experts", f"seed={a.seed}", f"env_steps_per_game={a.budget}",
        f"games=[{', '.join(a.games)}]", f"eval.episodes={a.episodes}",
        "eval.every_iterations=1000000",  # only the final evaluation
        f"output_dir={work / 'runs'}", f"mlflow.tracking_uri=sqlite:///{work / 'mlflow.db'}",
        "mlflow.experiment=minatar_experts", *a.set])
    t0 = time.perf_counter()
    out = train(cfg, a.config, progress=not a.no_progress)
    train_s = time.perf_counter() - t0
    evaluation = json.loads((Path(out["run_dir"]) / "evaluation.json").read_text())["games"]
    client = mlflow.tracking.MlflowClient(out["tracking_uri"])
    results = {}
    for g in a.games:
        scores = evaluation[g]["scores"]
        curve = sorted(client.get_metric_history(out["mlflow_run_id"], f"train/return/{g}"), key=lambda m: m.step)
        results[g] = {"score": evaluation[g]["score"], "std": evaluation[g]["std"],
                      "ci_low": evaluation[g]["ci_low"], "ci_high": evaluation[g]["ci_high"],
                      "mean_length": sum(evaluation[g]["lengths"]) / len(scores),
                      "truncated": evaluation[g]["truncated"],
                      "stderr": evaluation[g]["std"] / max(1, len(scores)) ** 0.5,
                      "episodes": evaluation[g]["episodes"], "env_steps": out["env_steps_per_game"],
                      "seed": a.seed, "train_s": round(train_s, 1),
                      "train_curve": [[m.step, m.value] for m in curve],
                      "checkpoint": str(Path(out["run_dir"]) / "experts" / g / "latest.pt")}
    return results


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=1_000_000, help="env steps per game")
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", default=str(ROOT / "configs" / "minatar5.yaml"))
    p.add_argument("--games", nargs="+", default=GAMES)
    p.add_argument("--set", nargs="*", default=[], metavar="key=value", help="more config overrides")
    p.add_argument("--work", help="run folder and MLflow store (default: a new temporary folder)")
    p.add_argument("--reference", default=str(REFERENCE), help="JSON whose 'expert' section is replaced")
    p.add_argument("--no-write", action="store_true", help=f"do not update --reference")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    work = Path(a.work or tempfile.mkdtemp(prefix="byot_experts_"))
    t0 = time.perf_counter()
    results = train_experts(a, work)
    for g, r in results.items():
        print(f"{g:<16} {r['score']:8.2f} +- {r['stderr']:.2f}  ({r['env_steps']:,} steps)")
    if a.no_write:
        return results
    path = Path(a.reference)
    ref = json.loads(path.read_text()) if path.exists() else {}
    ref["expert"] = results
    ref.setdefault("commands", {})["expert"] = "python benchmarks/minatar_experts.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    ref.setdefault("machine", {})["expert"] = {
        "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
        "python": platform.python_version(), "date": datetime.now(timezone.utc).isoformat(),
        "wall_s": round(time.perf_counter() - t0, 1), "budget_per_game": a.budget,
        "config": Path(a.config).name}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(ref, indent=2) + "\n")
    print(f"wrote the expert section of {path}")
    return results


if __name__ == "__main__":
    main()
