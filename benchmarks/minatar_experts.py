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
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_info  # noqa: E402
REFERENCE = ROOT / "byot_ray" / "data" / "minatar_reference.json"
GAMES = ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]


def train_experts(a: argparse.Namespace, work: Path) -> dict[str, dict]:
    """The run, through the library; returns the per-game entries of the reference."""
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
    return reference_entries(Path(out["run_dir"]), out["tracking_uri"], out["mlflow_run_id"],
                             round(time.perf_counter() - t0, 1))


def reference_entries(run_dir: Path, tracking_uri: str, run_id: str, train_s: float | None) -> dict[str, dict]:
    """Per game: the final evaluation of a finished ``ppo_experts`` run (its
    ``evaluation.json``) with the expert's training curve and checkpoint."""
    import mlflow
    import yaml

    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    if config["algo"] != "ppo_experts":
        raise SystemExit(f"{run_dir}: algo={config['algo']}, not ppo_experts")
    client = mlflow.tracking.MlflowClient(tracking_uri)
    results = {}
    for g, ev in evaluation["games"].items():
        scores = ev["scores"]
        curve = sorted(client.get_metric_history(run_id, f"train/return/{g}"), key=lambda m: m.step)
        results[g] = {"score": ev["score"], "std": ev["std"], "ci_low": ev["ci_low"], "ci_high": ev["ci_high"],
                      "stderr": ev["std"] / max(1, len(scores)) ** 0.5, "episodes": ev["episodes"],
                      "mean_length": sum(ev["lengths"]) / len(scores), "truncated": ev["truncated"],
                      "env_steps": evaluation["step"], "seed": config["seed"], "train_s": train_s,
                      "train_curve": [[m.step, m.value] for m in curve],
                      "checkpoint": str(run_dir / "experts" / g / "latest.pt")}
    return results


def finished_run(run_dir: Path) -> tuple[str, str]:
    """(tracking URI, MLflow run id) of a finished run folder."""
    import torch
    import yaml

    if not (run_dir / "DONE").exists():
        raise SystemExit(f"{run_dir}: not a finished run (no DONE file)")
    ckpt = torch.load(run_dir / "latest.pt", weights_only=True, map_location="cpu")
    uri = yaml.safe_load((run_dir / "config.yaml").read_text())["mlflow"]["tracking_uri"]
    uri = uri or os.environ.get("MLFLOW_TRACKING_URI")
    if not uri:
        raise SystemExit(f"{run_dir}: its config names no MLflow store; set MLFLOW_TRACKING_URI")
    return uri, ckpt["mlflow_run_id"]


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=1_000_000, help="env steps per game")
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", default=str(ROOT / "configs" / "minatar5.yaml"))
    p.add_argument("--games", nargs="+", default=GAMES)
    p.add_argument("--set", nargs="*", default=[], metavar="key=value", help="more config overrides")
    p.add_argument("--work", help="run folder and MLflow store (default: a new temporary folder)")
    p.add_argument("--from-run", metavar="RUN_DIR",
                   help="take the experts of a finished algo=ppo_experts run folder instead of training "
                        "(e.g. the learning benchmark's ppo_experts-seed0 run)")
    p.add_argument("--reference", default=str(REFERENCE), help="JSON whose 'expert' section is replaced")
    p.add_argument("--no-write", action="store_true", help=f"do not update --reference")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    work = Path(a.work or tempfile.mkdtemp(prefix="byot_experts_"))
    t0 = time.perf_counter()
    if a.from_run:
        run_dir = Path(a.from_run)
        results = reference_entries(run_dir, *finished_run(run_dir), train_s=None)
        a.budget = next(iter(results.values()))["env_steps"]
    else:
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
        **machine_info(()), "date": datetime.now(timezone.utc).isoformat(),
        "wall_s": round(time.perf_counter() - t0, 1), "budget_per_game": a.budget,
        "config": Path(a.config).name}
    write_json(path, ref, indent=2)
    print(f"wrote the expert section of {path}")
    return results


if __name__ == "__main__":
    main()
