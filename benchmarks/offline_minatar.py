"""Offline policy distillation on MinAtar-5 (paper Sec. V-B): how much of its single-game
experts' scores one student recovers, against the dataset size.

    python benchmarks/offline_minatar.py                       # sizes 1e4 1e5 1e6, seeds 0 1
    python benchmarks/offline_minatar.py --sizes 100000 --seeds 0 --budget 327680
    python benchmarks/offline_minatar.py --from-cache          # re-render JSON + PNG only
    python benchmarks/offline_minatar.py --pool A.json B.json --pool-size 100000 --out P.json
                                       # pool the re-evaluated results of experts of two seeds
    python benchmarks/offline_minatar.py --pool A.json B.json --size-study S.json --out P.json --plot P.png
                                       # ... citing (and plotting) S.json's recovery against dataset size
    python benchmarks/offline_minatar.py --student-driven 0.5 --seeds 0 --reevaluate 512
                                       # no dataset: live experts, half the envs played by the student
    python benchmarks/offline_minatar.py --budget-study P1.json P2.json ... --out B.json --plot B.png
                                       # pooled results against the transitions distilled, per recipe

1. **Experts**: the single-game PPO experts of the learning benchmark
   (``benchmarks/learning_minatar.py --methods ppo_experts``: 983,040 steps per game), found
   in its work folder, or ``--experts-dir`` (a ``ppo_experts`` run's ``experts/`` folder).
2. **Datasets**: ``byot_ray.dataset.collect`` with those experts on the training settings of
   ``--config``, one per size (transitions per game; the same seed, so a smaller dataset is
   not a prefix of a bigger one but an independent collection), with every expert's own
   evaluation score (the recovery's denominator) in its manifest.
3. **Students**: ``algo=offline_pd`` from each dataset for ``--budget`` transitions read per
   game (several passes over small datasets), one run per seed; recovery = student
   evaluation score / expert evaluation score per game (``eval/recovery/<game>``, the
   paper's "recovers an average of 86.1%"), and the ENS-based ratio beside it.

``--student-driven F`` replaces steps 2-3 by students distilled from the live experts with
``offline_pd.student_driven=F`` (DAgger-style: the student plays that share of the envs, the
experts label every state); every transition is fresh, so such a unit's "size" is the
budget itself (``dataset_transitions_per_game`` = ``--budget``).

Each finished dataset and (size, seed) run is cached under ``--work`` (default
``~/.cache/byot_ray/offline_minatar``) and skipped on a re-run with the same settings.
Writes ``--out`` (JSON: ``mean_recovery``, ``per_game_recovery``, ``games_over_95pct``,
``expert_budget_per_game``, ``dataset_transitions_per_game``, ``seeds``, ``command``, ...)
for the largest size, every size under ``by_size``, and ``--plot`` (recovery against size).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_summary as machine  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "configs/minatar5.yaml"))
    p.add_argument("--experts-dir", help="<ppo_experts run>/experts (default: the learning benchmark's seed 0)")
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--budget", type=int, default=983_040, help="transitions read per game per student")
    p.add_argument("--eval-every", type=int, default=20, help="iterations between evaluations")
    p.add_argument("--work", default=str(Path.home() / ".cache/byot_ray/offline_minatar"))
    p.add_argument("--out", default=str(ROOT / "benchmarks/results/offline_minatar.json"))
    p.add_argument("--plot", default=str(ROOT / "benchmarks/results/offline_minatar.png"))
    p.add_argument("--from-cache", action="store_true", help="only re-render from the cached units")
    p.add_argument("--reevaluate", type=int, metavar="EPISODES",
                   help="also play every finished student and its experts for EPISODES games per game "
                        "(same protocol, more games: narrows the recovery's interval)")
    p.add_argument("--pool", nargs="+", metavar="JSON", help="only pool these --out files (one per experts' "
                   "seed, re-evaluated) at --pool-size into --out")
    p.add_argument("--pool-size", default="100000", help="the by_size entry --pool reads")
    p.add_argument("--size-study", metavar="JSON", help="with --pool: a --out file over several sizes whose "
                   "recovery against dataset size the pooled result cites (its re-evaluated means per size) and --plot draws")
    p.add_argument("--budget-study", nargs="+", metavar="JSON", help="only collect these --pool results "
                   "(any recipes and budgets) into --out and plot their recovery against the transitions "
                   "each student distilled per game")
    p.add_argument("--student-driven", type=float, metavar="SHARE",
                   help="no dataset: distil from the live experts with offline_pd.student_driven=SHARE")
    p.add_argument("overrides", nargs="*", help="config overrides for the students (key=value)")
    return p.parse_args(argv)


def find_experts(args) -> Path:
    if args.experts_dir:
        return Path(args.experts_dir)
    runs = Path.home() / ".cache/byot_ray/learning_minatar/runs"  # <method>-seed<s>[-<setting>]/<stamp>/experts
    done = sorted((r for r in [*runs.glob("ppo_experts-seed0/*/experts"), *runs.glob("ppo_experts-seed0-*/*/experts")]
                   if (r.parent / "DONE").exists()), key=lambda r: r.parent.name)
    if not done:
        sys.exit("no experts: run python benchmarks/learning_minatar.py --methods ppo_experts --seeds 0 "
                 "(983,040 steps per game), or pass --experts-dir")
    return done[-1]


def _load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def _save(path: Path, obj: dict) -> None:
    write_json(path, obj, indent=1, sort_keys=True)


def dataset_for(args, cfg, games, experts_dir: Path, size: int, work: Path) -> Path:
    from byot_ray.dataset import collect

    experts = {g: str(experts_dir / g / "latest.pt") for g in games}
    t = time.perf_counter()
    root = collect(cfg, games, experts, work / "datasets" / f"n{size}", size, seed=0,
                   say=lambda s: print(f"[offline_minatar] n={size:,}: {s}", flush=True))
    print(f"[offline_minatar] dataset n={size:,} ready ({time.perf_counter() - t:.0f} s)", flush=True)
    return root


def run_name(args, size: int, seed: int) -> str:
    if args.student_driven is not None:
        return f"offline_pd-live-sd{args.student_driven:g}-seed{seed}"
    return f"offline_pd-n{size}-seed{seed}"


def run_student(args, dataset: Path | None, size: int, seed: int, work: Path,
                experts_dir: Path | None = None, games: list[str] | None = None) -> dict:
    """One student from ``dataset``, or (``--student-driven``, dataset None) from the live
    experts of ``experts_dir``."""
    import mlflow

    from byot_ray.algorithms.loop import train
    from byot_ray.config import load_config
    from byot_ray.dataset import ExpertDataset

    name = run_name(args, size, seed)
    source = [f"offline_pd.dataset={dataset}"] if dataset is not None else [
        "expert_checkpoints={" + ", ".join(f"{g}: '{experts_dir / g / 'latest.pt'}'" for g in games) + "}",
        f"offline_pd.student_driven={args.student_driven}"]
    cfg = load_config(args.config, [
        "algo=offline_pd", *source, f"seed={seed}", f"env_steps_per_game={args.budget}",
        f"eval.every_iterations={args.eval_every}", f"output_dir={work / 'runs'}",
        f"mlflow.tracking_uri=sqlite:///{work / 'mlflow.db'}", "mlflow.experiment=offline_minatar",
        f"mlflow.run_name={name}", *args.overrides])
    t = time.perf_counter()
    out = train(cfg, progress=False)
    student = {r["game"]: r["eval_score"] for r in out["rows"]}
    if dataset is not None:
        ds = ExpertDataset(dataset)
        expert = {g: ds.expert_score(g) for g in student}
        transitions = ds.meta["transitions_per_game"]
    else:  # the experts' evaluation at the start of the live run (same protocol)
        m = mlflow.tracking.MlflowClient(out["tracking_uri"]).get_run(out["mlflow_run_id"]).data.metrics
        expert = {g: m[f"eval/expert_score/{g}"] for g in student}
        transitions = args.budget  # every transition played fresh
    from byot_ray.reporting.scoring import recovery_metrics

    rec = recovery_metrics(student, expert, "ens", list(student))
    return {"size": size, "seed": seed, "student_score": student, "expert_score": expert,
            "recovery": {g: rec.get(f"eval/recovery/{g}") for g in student},
            "recovery_ens": {g: rec.get(f"eval/recovery_ens/{g}") for g in student},
            "recovery_mean": rec.get("eval/recovery_mean"), "recovery_ens_mean": rec.get("eval/recovery_ens_mean"),
            "ens_iqm": out["aggregates"].get("ens_iqm"), "wall_s": time.perf_counter() - t,
            "iterations": out["iterations"], "mlflow_run_id": out["mlflow_run_id"], "run_name": name,
            "student_driven": args.student_driven, "dataset_transitions_per_game": transitions}


def _pct(x) -> str:
    """A recovery as a percentage; undefined (an expert that scored 0) as n/a."""
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def diagnostics(unit: dict, work: Path) -> dict:
    """From the unit's MLflow run and dataset: per game the student's 95% interval over
    episodes, the expert's, the recovery's range they allow (student low / expert high ..
    student high / expert low), and the KL left to the expert after the last distillation."""
    import mlflow

    from byot_ray.dataset import ExpertDataset

    client = mlflow.tracking.MlflowClient(tracking_uri=f"sqlite:///{work / 'mlflow.db'}")
    m = client.get_run(unit["mlflow_run_id"]).data.metrics
    live = unit.get("student_driven") is not None
    ds = None if live else ExpertDataset(work / "datasets" / f"n{unit['size']}")
    out = {}
    for g in unit["student_score"]:
        # a live run logs its experts' scores only: their interval is the re-evaluation's
        e = {"ci_low": None, "ci_high": None} if live else ds.manifest(g)["expert_eval"]
        s_lo, s_hi = m.get(f"eval/score_ci_low/{g}"), m.get(f"eval/score_ci_high/{g}")
        rng = None
        if s_lo is not None and e["ci_low"] is not None and e["ci_low"] > 0:
            rng = [s_lo / e["ci_high"], s_hi / e["ci_low"]]
        out[g] = {"student_ci": [s_lo, s_hi], "expert_ci": [e["ci_low"], e["ci_high"]], "recovery_range": rng,
                  "distill_kl_final": m.get(f"distill/kl/{g}")}
    return out


def reevaluate(unit: dict, episodes: int, work: Path, experts_dir: Path) -> dict:
    """The unit's final student and the experts, each played for ``episodes`` whole games
    per game by the evaluation protocol (student: its run's evaluation seeds; experts: the
    dataset's), and the recovery on those scores."""
    import glob

    import torch

    from byot_ray.learning.evaluation import evaluate_games, expert_policies, free_cores, run_policies

    torch.set_num_threads(1)
    name = unit.get("run_name", f"offline_pd-n{unit['size']}-seed{unit['seed']}")
    run_dir = Path(sorted(glob.glob(str(work / "runs" / name / "*" / "DONE")))[-1]).parent
    cfg, games, student_policies = run_policies(run_dir)
    students = evaluate_games(cfg, games, student_policies, unit["seed"], episodes, workers=free_cores())
    experts = evaluate_games(cfg, games, expert_policies(cfg, games, experts_dir), 0, episodes, workers=free_cores())
    out = {}
    for g in games:
        student, expert = students[g], experts[g]
        recovery = student["score"] / expert["score"] if expert["score"] > 0 else None  # undefined at 0
        out[g] = {"student": student, "expert": expert, "recovery": recovery}
    out["recovery_mean"] = _mean([out[g]["recovery"] for g in games])
    out["episodes"] = episodes
    return out


def _reevaluated(us: list[dict], games: list[str]) -> dict | None:
    done = [u["reevaluation"] for u in us if "reevaluation" in u]
    if not done:
        return None
    return {"episodes": done[0]["episodes"], "seeds": [u["seed"] for u in us if "reevaluation" in u],
            "mean_recovery": _mean([d["recovery_mean"] for d in done]),
            "per_game_recovery": {g: _mean([d[g]["recovery"] for d in done]) for g in games},
            "per_seed": [{g: {"student": [d[g]["student"][k] for k in ("score", "ci_low", "ci_high")],
                              "expert": [d[g]["expert"][k] for k in ("score", "ci_low", "ci_high")]}
                          for g in games} for d in done]}


def summarize(units: list[dict], args, command: str, experts_dir: Path) -> dict:
    from byot_ray.learning.checkpoint import load_checkpoint

    games = sorted(units[0]["student_score"]) if units else []
    by_size = {}
    for size in sorted({u["size"] for u in units}):
        us = [u for u in units if u["size"] == size]
        per_game = {g: _mean([u["recovery"][g] for u in us]) for g in games}
        by_size[str(size)] = {
            "mean_recovery": _mean([u["recovery_mean"] for u in us]),
            "mean_recovery_ens": _mean([u["recovery_ens_mean"] for u in us]),
            "per_game_recovery": per_game,
            "per_game_recovery_ens": {g: _mean([u["recovery_ens"][g] for u in us]) for g in games},
            "per_seed_mean_recovery": {str(u["seed"]): u["recovery_mean"] for u in us},
            "games_over_95pct": sum(1 for v in per_game.values() if v is not None and v >= 0.95),
            "games_over_100pct": sum(1 for v in per_game.values() if v is not None and v >= 1.0),
            "student_score": {g: _mean([u["student_score"][g] for u in us]) for g in games},
            "expert_score": us[0]["expert_score"], "seeds": sorted(u["seed"] for u in us),
            "dataset_transitions_per_game": us[0]["dataset_transitions_per_game"],
            "wall_s_per_run": _mean([u["wall_s"] for u in us]),
            "diagnostics_per_seed": {str(u["seed"]): diagnostics(u, Path(args.work)) for u in us},
            "reevaluated": _reevaluated(us, games),
        }
    head = by_size[max(by_size, key=int)] if by_size else {}
    budget = None
    try:
        budget = load_checkpoint(experts_dir / games[0] / "latest.pt")["env_steps_per_game"]
    except Exception:  # noqa: BLE001 - reported as unknown
        pass
    return {
        "mean_recovery": head.get("mean_recovery"), "per_game_recovery": head.get("per_game_recovery"),
        "games_over_95pct": head.get("games_over_95pct"), "games_over_100pct": head.get("games_over_100pct"),
        "mean_recovery_ens": head.get("mean_recovery_ens"),
        "expert_budget_per_game": budget, "dataset_transitions_per_game": head.get("dataset_transitions_per_game"),
        "seeds": head.get("seeds"), "student_budget_transitions_per_game": args.budget,
        "student_driven": args.student_driven,  # null: from a dataset; else live, DAgger-style
        "student_overrides": args.overrides,  # the students' config beyond the recipe (part of it)
        "targets": {"mean_recovery": 0.95, "games_at_100pct": 3},
        "by_size": by_size, "experts": str(experts_dir), "config": os.path.relpath(args.config, ROOT),
        "command": command, "machine": machine(),
        "paper": {"mean_recovery_atari40": 0.861, "games_over_95pct_atari40": 15},
    }


def _sem(triple: list[float], episodes: int) -> float:
    """The standard error of a [mean, ci_low, ci_high] triple: its interval is Student-t 95%
    over ``episodes`` games (``byot_ray.learning.evaluation.score_summary``)."""
    from scipy import stats

    return (triple[2] - triple[1]) / 2 / float(stats.t.ppf(0.975, episodes - 1))


def student_vs_expert_z(per_seed: list[dict], episodes: int) -> dict:
    """Per game, (students' mean score - expert's score) / the standard error of that
    difference, from the re-evaluation's per-student-seed intervals (the students' seeds
    averaged; student and expert taken as independent samples, which is conservative).
    |z| < 1.96: the students and their expert are not told apart at 95%."""
    out = {}
    for g in per_seed[0]:
        students = [seed[g]["student"] for seed in per_seed]
        expert = per_seed[0][g]["expert"]
        mean = sum(t[0] for t in students) / len(students)
        var = sum(_sem(t, episodes) ** 2 for t in students) / len(students) ** 2 + _sem(expert, episodes) ** 2
        if var > 0:
            out[g] = (mean - expert[0]) / math.sqrt(var)
        else:  # every game scored the same: equal, or a difference no interval measures
            out[g] = 0.0 if mean == expert[0] else None
    return out


def pool(paths: list[Path], size: str, command: str) -> dict:
    """One recovery over experts of several seeds: each ``--out`` file holds one experts'
    seed with its students re-evaluated at ``size``; a game's pooled recovery is the mean over
    the experts' seeds of that seed's recovery (its students' mean score / its expert's
    score), so every expert counts the same whatever its score."""
    import re

    parts = []
    for path in paths:
        d = json.loads(Path(path).read_text())
        if size not in d.get("by_size", {}) or not d["by_size"][size].get("reevaluated"):
            raise SystemExit(f"--pool: {path} has no re-evaluated students at size {size} "
                             f"(sizes: {sorted(d.get('by_size', {}))})")
        entry, again = d["by_size"][size], d["by_size"][size]["reevaluated"]
        seed = re.search(r"ppo_experts-seed(\d+)", d["experts"])
        parts.append({"file": os.path.relpath(Path(path).resolve(), ROOT), "experts": d["experts"],
                      "experts_seed": int(seed.group(1)) if seed else None, "student_seeds": again["seeds"],
                      "episodes": again["episodes"], "mean_recovery": again["mean_recovery"],
                      "per_game_recovery": again["per_game_recovery"],
                      "per_game_z": student_vs_expert_z(again["per_seed"], again["episodes"])
                      if again.get("per_seed") else None,
                      "expert_budget_per_game": d["expert_budget_per_game"],
                      "dataset_transitions_per_game": entry["dataset_transitions_per_game"],
                      "student_budget_transitions_per_game": d.get("student_budget_transitions_per_game"),
                      "student_driven": d.get("student_driven"),
                      "student_overrides": d.get("student_overrides", []), "machine": d.get("machine")})
    seeds = [p["experts_seed"] for p in parts]
    if len(set(seeds)) < len(seeds):  # each expert counts once
        raise SystemExit(f"--pool: the files share experts' seeds ({dict(zip([p['file'] for p in parts], seeds))})")
    read = {p["file"]: p["student_budget_transitions_per_game"] for p in parts}
    if len(set(read.values())) > 1:  # one recovery is one recipe: students that read as much
        raise SystemExit(f"--pool: the files' students read different budgets per game ({read})")
    driven = {p["file"]: p["student_driven"] for p in parts}
    if len(set(driven.values())) > 1:  # ... and learnt from the same states
        raise SystemExit(f"--pool: the files' students mix datasets and student-driven play ({driven})")
    overrides = {p["file"]: p["student_overrides"] for p in parts}
    if len({json.dumps(o) for o in overrides.values()}) > 1:  # ... and were configured alike
        raise SystemExit(f"--pool: the files' students ran with different config overrides ({overrides})")
    games = sorted(parts[0]["per_game_recovery"])
    if any(sorted(p["per_game_recovery"]) != games for p in parts):
        raise SystemExit(f"--pool: the files do not hold the same games ({[sorted(p['per_game_recovery']) for p in parts]})")
    per_game = {g: _mean([p["per_game_recovery"][g] for p in parts]) for g in games}
    defined = [v for v in per_game.values() if v is not None]
    targets = {"mean_recovery": 0.95, "games_at_100pct": 3}
    over_100 = sum(1 for v in defined if v >= 1.0)
    mean = _mean(defined)
    zs = [p["per_game_z"] for p in parts]
    noise = None if any(z is None for z in zs) else {  # which games are told apart from their experts
        "below_expert": sorted(g for g in games if any(z[g] is not None and z[g] <= -1.96 for z in zs)),
        "above_expert": sorted(g for g in games if any(z[g] is not None and z[g] >= 1.96 for z in zs)),
        "within_noise": sorted(g for g in games if all(z[g] is not None and abs(z[g]) < 1.96 for z in zs))}
    return {
        "mean_recovery": mean, "per_game_recovery": per_game,
        "games_over_95pct": sum(1 for v in defined if v >= 0.95), "games_over_100pct": over_100,
        "expert_budget_per_game": min(p["expert_budget_per_game"] for p in parts),
        "dataset_transitions_per_game": min(p["dataset_transitions_per_game"] for p in parts),
        "student_budget_transitions_per_game": parts[0]["student_budget_transitions_per_game"],
        "student_driven": parts[0]["student_driven"], "student_overrides": parts[0]["student_overrides"],
        "seeds": {"experts": [p["experts_seed"] for p in parts], "students": parts[0]["student_seeds"]},
        "episodes_per_game": parts[0]["episodes"], "targets": targets,
        "targets_met": {"mean_recovery": mean is not None and mean >= targets["mean_recovery"],
                        "games_at_100pct": over_100 >= targets["games_at_100pct"]},
        "student_vs_expert_at_95pct": noise,
        "per_experts_seed": parts, "command": command,
        "machine": ", ".join(sorted({str(p["machine"]) for p in parts})),  # where the students ran
        "paper": {"mean_recovery_atari40": 0.861, "games_over_95pct_atari40": 15},
    }


def size_study(d: dict, path: Path) -> dict:
    """The recovery against dataset size of another --out file ``d`` (read from ``path``),
    as its re-evaluated means (the runs' own where a size was not re-evaluated), for the
    pooled result to cite."""
    if len(d.get("by_size", {})) < 2:
        raise SystemExit(f"--size-study: {path} holds {len(d.get('by_size', {}))} dataset size(s), not several")
    sizes = {}
    for size, entry in sorted(d["by_size"].items(), key=lambda kv: int(kv[0])):
        again = entry.get("reevaluated")
        best = again or entry
        sizes[size] = {"dataset_transitions_per_game": entry["dataset_transitions_per_game"],
                       "mean_recovery": best["mean_recovery"], "per_game_recovery": best["per_game_recovery"],
                       "episodes_per_game": again["episodes"] if again else None, "seeds": entry["seeds"]}
    return {"file": os.path.relpath(path.resolve(), ROOT), "experts": d["experts"],
            "expert_budget_per_game": d["expert_budget_per_game"], "by_size": sizes}


def recipe_name(student_driven, overrides=()) -> str:
    """How the students learnt: from a dataset or student-driven play, with any config
    overrides (e.g. ``distill.anneal_lr=true``) as part of the recipe."""
    return " ".join([f"student_driven={student_driven:g}" if student_driven else "dataset", *overrides])


def budget_study(paths: list[Path], command: str) -> dict:
    """Pooled results (``--pool`` outputs) ordered by recipe and by the transitions each
    student distilled per game: does more distillation close the gap, and in which recipe."""
    recipes: dict[str, list] = {}
    for path in paths:
        d = json.loads(Path(path).read_text())
        if "per_experts_seed" not in d:
            raise SystemExit(f"--budget-study: {path} is not a --pool result (no per_experts_seed)")
        budget = d.get("student_budget_transitions_per_game")
        if not budget:
            raise SystemExit(f"--budget-study: {path} does not say how many transitions its students "
                             "distilled (student_budget_transitions_per_game)")
        recipes.setdefault(recipe_name(d.get("student_driven"), d.get("student_overrides", [])), []).append({
            "file": os.path.relpath(Path(path).resolve(), ROOT), "transitions_per_game": budget,
            "dataset_transitions_per_game": d["dataset_transitions_per_game"],
            "mean_recovery": d["mean_recovery"], "per_game_recovery": d["per_game_recovery"],
            "games_over_100pct": d["games_over_100pct"], "seeds": d["seeds"],
            "episodes_per_game": d["episodes_per_game"], "expert_budget_per_game": d["expert_budget_per_game"],
            "student_vs_expert_at_95pct": d.get("student_vs_expert_at_95pct")})
    for name, rows in recipes.items():
        rows.sort(key=lambda r: r["transitions_per_game"])
        budgets = [r["transitions_per_game"] for r in rows]
        if len(set(budgets)) < len(budgets):
            raise SystemExit(f"--budget-study: two files of recipe {name} at the same budget ({budgets})")
    experts = {r["file"]: r["expert_budget_per_game"] for rows in recipes.values() for r in rows}
    if len(set(experts.values())) > 1:  # one study, one set of experts
        raise SystemExit(f"--budget-study: the files' experts were trained for different budgets ({experts})")
    return {"recipes": recipes, "expert_budget_per_game": next(iter(experts.values())), "command": command}


def plot_budget_study(study: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.get_cmap("tab10").colors  # one per recipe (zip would drop recipes past the palette)
    for k, (name, rows) in enumerate(sorted(study["recipes"].items())):
        color = colors[k % len(colors)]
        x = [r["transitions_per_game"] for r in rows]
        ax.plot(x, [100 * r["mean_recovery"] for r in rows], color=color, lw=2.5, marker="s",
                label=f"{name}: mean")
        for g in sorted(rows[0]["per_game_recovery"]):
            ax.plot(x, [100 * (r["per_game_recovery"][g] or float("nan")) for r in rows], color=color,
                    alpha=0.35, lw=1, marker=".")
            ax.annotate(g, (x[-1], 100 * (rows[-1]["per_game_recovery"][g] or float("nan"))), fontsize=7,
                        color=color, alpha=0.7, xytext=(3, 0), textcoords="offset points")
    ax.axhline(95, color="grey", ls="--", lw=1)
    ax.axhline(100, color="grey", ls=":", lw=1)
    ax.set_xscale("log", base=2)
    ticks = sorted({r["transitions_per_game"] for rows in study["recipes"].values() for r in rows})
    ax.set_xticks(ticks, [f"{t:,}" for t in ticks], fontsize=8)
    ax.minorticks_off()
    ax.set_xlabel("transitions distilled per game per student")
    ax.set_ylabel("recovery, pooled over experts' seeds (%)")
    ax.set_title("Offline PD on MinAtar-5: recovery against distillation, per recipe\n"
                 "(thin lines: the games; re-evaluated students and experts)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted(summary["by_size"], key=int)
    if not sizes:
        return
    x = [int(s) for s in sizes]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    games = sorted(summary["by_size"][sizes[0]]["per_game_recovery"])
    for g in games:
        ax.plot(x, [100 * (summary["by_size"][s]["per_game_recovery"][g] or float("nan")) for s in sizes],
                marker="o", alpha=0.6, label=g)
    ax.plot(x, [100 * summary["by_size"][s]["mean_recovery"] for s in sizes], color="black", lw=2.5,
            marker="s", label="mean (the runs' evaluation)")
    again = [summary["by_size"][s].get("reevaluated") for s in sizes]
    if all(again):  # the same students and experts over more games: the precise figure
        ax.plot(x, [100 * r["mean_recovery"] for r in again], color="black", lw=2.5, ls="--", marker="D",
                label=f"mean, re-evaluated over {again[0]['episodes']} games")
    ax.axhline(95, color="grey", ls="--", lw=1)
    ax.axhline(100, color="grey", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("dataset size (transitions per game); per-game lines: the runs' own evaluation")
    ax.set_ylabel("recovery: student score / expert score (%)")
    budget = summary.get("expert_budget_per_game")
    ax.set_title("Offline policy distillation on MinAtar-5: recovery of the experts' scores"
                 + (f"\n(experts trained {budget:,} env steps per game)" if budget else ""))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    args = parse_args(argv)
    command = "python benchmarks/offline_minatar.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    if args.budget_study:
        study = budget_study([Path(p) for p in args.budget_study], command.strip())
        write_json(args.out, study, indent=1)
        plot_budget_study(study, Path(args.plot))
        for name, rows in study["recipes"].items():
            print(f"[offline_minatar] {name}: " + ", ".join(
                f"{r['transitions_per_game']:,} -> {_pct(r['mean_recovery'])} ({r['games_over_100pct']}/5 >= 100%)"
                for r in rows))
        return study
    if args.pool:
        pooled = pool([Path(p) for p in args.pool], args.pool_size, command.strip())
        if args.size_study:  # --plot: that file's recovery against dataset size
            study = json.loads(Path(args.size_study).read_text())
            pooled["size_study"] = size_study(study, Path(args.size_study))
            plot(study, Path(args.plot))
        write_json(args.out, pooled, indent=1)
        print(f"[offline_minatar] pooled over experts' seeds {pooled['seeds']['experts']}: mean recovery "
              f"{_pct(pooled['mean_recovery'])}, {pooled['games_over_100pct']}/5 games >= 100%, "
              + ", ".join(f"{g} {_pct(v)}" for g, v in pooled["per_game_recovery"].items())
              + (f"; not told apart from their experts at 95%: {pooled['student_vs_expert_at_95pct']['within_noise']}"
                 if pooled["student_vs_expert_at_95pct"] else ""))
        return pooled
    from byot_ray.config import load_config
    from byot_ray.envs import resolve_games

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    cache_path = work / "units.json"
    cache = _load(cache_path)
    experts_dir = find_experts(args)
    setting = json.dumps({"budget": args.budget, "config": Path(args.config).read_text(), "overrides": args.overrides,
                          "eval_every": args.eval_every, "experts": str(experts_dir),
                          **({"student_driven": args.student_driven} if args.student_driven is not None else {})},
                         sort_keys=True)
    if args.student_driven is not None:  # live: one "size", the budget (every transition fresh)
        args.sizes = [args.budget]
    if not args.from_cache:
        cfg = load_config(args.config)
        games = resolve_games(cfg.suite, cfg.games)
        for size in args.sizes:
            live = args.student_driven is not None
            dataset = None if live else dataset_for(args, cfg, games, experts_dir, size, work)
            for seed in args.seeds:
                key = run_name(args, size, seed).removeprefix("offline_pd-")
                if key in cache and cache[key]["setting"] == setting:
                    continue
                print(f"[offline_minatar] student {key}", flush=True)
                cache[key] = {"setting": setting, "result": run_student(args, dataset, size, seed, work,
                                                                        experts_dir, games)}
                _save(cache_path, cache)
                r = cache[key]["result"]
                print(f"[offline_minatar] {key}: mean recovery {_pct(r['recovery_mean'])} "
                      f"({r['wall_s'] / 60:.1f} min)", flush=True)
    reeval_path = work / "reevaluations.json"  # apart from units.json: another run may be writing that
    reevaluations = _load(reeval_path)
    if args.reevaluate:
        for key, v in cache.items():
            r = v["result"]
            if v["setting"] == setting and r["size"] in args.sizes and r["seed"] in args.seeds \
                    and reevaluations.get(key, {}).get("episodes") != args.reevaluate:
                print(f"[offline_minatar] re-evaluating {key} over {args.reevaluate} games per game", flush=True)
                reevaluations[key] = reevaluate(r, args.reevaluate, work, experts_dir)
                _save(reeval_path, reevaluations)
    for key, v in cache.items():
        if key in reevaluations:
            v["result"]["reevaluation"] = reevaluations[key]
    units = [v["result"] for k, v in cache.items() if v["setting"] == setting
             and v["result"]["size"] in args.sizes and v["result"]["seed"] in args.seeds]
    summary = summarize(units, args, command.strip(), experts_dir)
    write_json(args.out, summary, indent=1)
    plot(summary, Path(args.plot))
    for size, s in summary["by_size"].items():
        print(f"[offline_minatar] n={int(size):,}: mean recovery {_pct(s['mean_recovery'])} "
              f"(ENS-based {_pct(s['mean_recovery_ens'])}), {s['games_over_95pct']}/5 games >= 95%, "
              f"{s['games_over_100pct']}/5 >= 100%, seeds {s['seeds']}")
    return summary


if __name__ == "__main__":
    main()
