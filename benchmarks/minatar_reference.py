"""The fixed, strong reference the MinAtar learning results are normalised by: single-game
PPO experts trained well past the benchmark's budget, on seeds of their own.

For every ``--seeds`` (default 1000 1001: apart from the dev seeds 0-2 and the test seeds
100-104 of ``benchmarks/learning_minatar.py``), one ``algo=ppo_experts`` run of ``--config``
(default configs/minatar5.yaml, so the reference has the PPO settings every method uses)
trains each game's own expert for ``--budget`` env steps (rounded up to whole iterations;
default 5,000,000 -> 5,079,040). Each expert is then played for ``--episodes`` (default
512) whole games greedily and as many sampling its policy, by the evaluation protocol and
seeds of its run. The table, with every seed's score and standard error per game and mode,
goes to ``--out`` (default ``byot_ray/data/reference/minatar_ppo_reference.json``), which
``byot_ray.reporting.references.minatar_ppo_reference`` reads; it is written once every seed is done.

    python benchmarks/minatar_reference.py                      # ~1.5 h per seed on 2 cores

Long: each finished seed is kept in ``<work>/partial.json`` (``--work`` defaults to
``~/.cache/byot_ray/minatar_reference``, outside the work tree; an interrupted seed resumes
from its last checkpoint), and in ``--snapshot`` (committed), so the next machine runs only
the seeds still missing.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_summary as machine  # noqa: E402
from byot_ray.seeding import REFERENCE_SEEDS, seed_role  # noqa: E402

MODES = ("greedy", "sampled")
VERSION = 1


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="benchmarks/minatar_reference.py", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(REFERENCE_SEEDS),
                   help=f"reference seeds ({list(REFERENCE_SEEDS)}: apart from the dev and test seeds)")
    p.add_argument("--budget", type=int, default=5_000_000, help="env steps per game (whole iterations, rounded up)")
    p.add_argument("--episodes", type=int, default=512, help="whole games per game and mode")
    p.add_argument("--config", default="configs/minatar5.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="key=value", dest="extra",
                   help="more config overrides (part of the reference's settings)")
    p.add_argument("--out", default="byot_ray/data/reference/minatar_ppo_reference.json")
    p.add_argument("--work", default=str(Path.home() / ".cache" / "byot_ray" / "minatar_reference"))
    p.add_argument("--snapshot", default="benchmarks/results/minatar_reference.cache.json",
                   help="committed copy of the finished seeds: imported where the work cache lacks them")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.budget <= 0 or a.episodes <= 0:
        p.error("--budget and --episodes must be > 0")
    a.seeds = list(dict.fromkeys(a.seeds))
    for seed in a.seeds:
        try:
            role = seed_role(seed)
        except ValueError as exc:
            p.error(f"--seeds: {exc}")
        if role != "reference":
            p.error(f"--seeds: {seed} is a {role} seed; a reference trains on seeds of its own {list(REFERENCE_SEEDS)}")
    return a


def _path(p: str) -> Path:
    path = Path(p)
    return path if path.is_absolute() else ROOT / path


def settings(a: argparse.Namespace) -> dict:
    """What a finished seed is reusable for: the same effective config (``config_digest``: file,
    bases, code defaults, budget and overrides) and the same games played."""
    from byot_ray.config import load_config, setting_digest

    path = _path(a.config)
    return {"budget": a.budget, "config": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
            "config_digest": setting_digest(load_config(path, [f"env_steps_per_game={a.budget}", *a.extra])),
            "extra": list(a.extra), "episodes": a.episodes}


def unit_digest(want: dict) -> str:
    """A seed's key and run name: its effective config, budget and games played, not how the
    config was written (the old value of a changed default given with --set is the same
    setting as the new default, and an interrupted seed resumes under either)."""
    key = {k: want[k] for k in ("budget", "config_digest", "episodes")}
    return hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]


def load_cache(path: Path) -> dict:
    if path.exists():
        data = json.loads(path.read_text())
        if data.get("version") == VERSION:
            return data
    return {"version": VERSION, "entries": {}}


def save_cache(path: Path, cache: dict) -> None:
    write_json(path, cache, indent=1)  # atomic


def train_seed(a: argparse.Namespace, seed: int, work: Path, name: str) -> dict:
    """One reference seed: the experts' run through the library, then each expert played
    ``--episodes`` games greedy and sampled on its run's evaluation seeds."""
    import torch

    from byot_ray.algorithms.loop import train
    from byot_ray.config import load_config
    from byot_ray.learning.evaluation import evaluate_games, free_cores, run_policies

    config = _path(a.config)
    cfg = load_config(config, [
        "algo=ppo_experts", f"seed={seed}", f"env_steps_per_game={a.budget}",
        "eval.every_iterations=8", f"output_dir={work / 'runs'}",
        f"mlflow.tracking_uri=sqlite:///{work / 'mlflow.db'}", "mlflow.experiment=minatar_reference",
        f"mlflow.run_name={name}", *a.extra])
    t0 = time.perf_counter()
    out = train(cfg, str(config), progress=not a.no_progress)
    train_s = time.perf_counter() - t0
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the run's evaluator
    try:
        run_cfg, games, policies = run_policies(out["run_dir"])
        played = {mode: evaluate_games(run_cfg, games, policies, seed, a.episodes, greedy=(mode == "greedy"),
                                       workers=free_cores()) for mode in MODES}
    finally:
        torch.set_num_threads(threads)
    return {"seed": seed, "settings": settings(a), "games": games,
            "played": {mode: {g: {"score": v["score"], "std": v["std"], "episodes": v["episodes"],
                                  # the standard error of the mean (score_summary's std has ddof 0)
                                  "stderr": v["std"] / max(1, v["episodes"] - 1) ** 0.5} for g, v in per.items()}
                       for mode, per in played.items()},
            "env_steps_per_game": out["env_steps_per_game"], "iterations": out["iterations"],
            "train_s": round(train_s, 1), "wall_s": round(time.perf_counter() - t0, 1),
            "run_dir": out["run_dir"], "ppo": _section(run_cfg, "ppo"), "finetune": _section(run_cfg, "finetune"),
            "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": machine()}


def _section(cfg, name: str) -> dict:
    from dataclasses import asdict

    return asdict(getattr(cfg, name))


def table(entries: list[dict], command: str) -> dict:
    """The reference table: per game and mode, every seed's score and stderr, and their mean."""
    games = entries[0]["games"]
    out_games = {}
    for g in games:
        out_games[g] = {}
        for mode in MODES:
            per_seed = [{"seed": e["seed"], **e["played"][mode][g]} for e in entries]
            out_games[g][mode] = {"score": sum(p["score"] for p in per_seed) / len(per_seed), "per_seed": per_seed}
    first = entries[0]
    return {
        "what": "single-game PPO reference experts: each seed's experts played for `episodes` whole games "
                "per game, greedy and sampled, by the evaluation protocol of configs/minatar5.yaml",
        "games": out_games, "seeds": [e["seed"] for e in entries], "budget_per_game": first["settings"]["budget"],
        "env_steps_per_game": first["env_steps_per_game"], "episodes": first["settings"]["episodes"],
        "config": first["settings"]["config"], "config_digest": first["settings"]["config_digest"],
        "extra_overrides": first["settings"]["extra"], "ppo": first["ppo"], "finetune": first["finetune"],
        "train_s_per_seed": [e["train_s"] for e in entries], "machines": sorted({e["machine"] for e in entries}),
        "command": command, "date": max(e["finished_at"] for e in entries),
    }


def main(argv: list[str] | None = None) -> dict | None:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse_args(argv)
    command = "python benchmarks/minatar_reference.py" + (" " + shlex.join(argv) if argv else "")
    work = _path(a.work)
    cache_path, snapshot = work / "partial.json", _path(a.snapshot)
    cache = load_cache(cache_path)
    for k, e in load_cache(snapshot)["entries"].items():
        cache["entries"].setdefault(k, e)
    want = settings(a)
    digest = unit_digest(want)
    for seed in a.seeds:
        key = f"seed{seed}@{digest}"
        if key in cache["entries"]:
            print(f"[minatar_reference] seed {seed}: cached ({cache['entries'][key]['finished_at']})", flush=True)
            continue
        print(f"[minatar_reference] seed {seed}: training {a.budget:,} steps per game", flush=True)
        cache["entries"][key] = train_seed(a, seed, work, f"reference-seed{seed}-{digest}")
        save_cache(cache_path, cache)
        save_cache(snapshot, {"version": VERSION, "entries": {**load_cache(snapshot)["entries"], key: cache["entries"][key]}})
        e = cache["entries"][key]
        print(f"[minatar_reference] seed {seed}: done in {e['wall_s']:.0f} s: " + ", ".join(
            f"{g} {e['played']['greedy'][g]['score']:.2f}/{e['played']['sampled'][g]['score']:.2f}" for g in e["games"])
            + " (greedy/sampled)", flush=True)
    entries = [cache["entries"][f"seed{s}@{digest}"] for s in a.seeds]
    ref = table(entries, command)
    out = _path(a.out)
    write_json(out, {"version": VERSION, **ref}, indent=2)  # atomic: the table the library reads is never half-written
    print(f"[minatar_reference] wrote {out}", flush=True)
    return ref


if __name__ == "__main__":
    main()
