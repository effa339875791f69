"""Scoring: normalised scores and the end-of-run results table, one module for the
training run (``runtime``), the offline students' recovery (``algorithms.offline_pd``) and
the report (``byot_ray.reporting.report``), so every one of them normalises alike.

Atari scores are human-normalised (HNS). MinAtar has no human scores, so its scores are
expert-normalised (ENS): 0 = the uniform-random policy, 1 = our single-game PPO expert:
the fixed reference (``byot_ray/data/reference/minatar_ppo_reference.json``, trained past
the benchmark budget) where it exists, else the stored experts of
``byot_ray/data/minatar_reference.json`` (``references.minatar_expert``).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Callable

from byot_ray.envs import game_kind
from byot_ray.files import write_atomic
from byot_ray.reporting import metrics, references


def norm_name(games: list[str]) -> str:
    """``hns`` for Atari, ``ens`` for MinAtar: the normalised score's name in every metric."""
    return "hns" if game_kind(games[0]) == "atari" else "ens"


def normalizer(games: list[str], expert: dict[str, float] | None = None,
               random: dict[str, float] | None = None) -> Callable[[str, float], float]:
    """``(game, score) -> normalised score`` for the suite of ``games``.

    For MinAtar, ``random`` defaults to the stored random policy and ``expert`` to
    ``references.minatar_expert`` (the fixed reference where it exists); pass the experts
    of the same run to get the ENS of a learning benchmark.
    """
    if norm_name(games) == "hns":
        return references.human_normalized
    ref = references.minatar_reference()
    random = random or references.minatar_reference_scores("random")
    expert = expert or references.minatar_expert(games)[0]
    missing = [g for g in games if g not in random or g not in expert]
    if missing:
        raise KeyError(f"no MinAtar random/expert reference for {missing}; run "
                       f"benchmarks/minatar_random.py and benchmarks/minatar_experts.py "
                       f"(have: {sorted(ref)})")
    return lambda game, score: references.expert_normalized(game, score, random, expert)


def results_rows(games: list[str], eval_scores: dict[str, float],
                 train_returns: dict[str, float], eval_ci: dict[str, list[float]] | None = None
                 ) -> tuple[list[dict], dict[str, float]]:
    """Per-game rows (score with its 95% interval over episodes, normalised score, teacher
    training return) and aggregates."""
    name = norm_name(games)
    norm = normalizer(games)
    rows, normed = [], {}
    for g in games:
        score = eval_scores.get(g, math.nan)
        n = norm(g, score) if not math.isnan(score) else math.nan
        if not math.isnan(n):
            normed[g] = n
        low, high = (eval_ci or {}).get(g, (math.nan, math.nan))
        rows.append({"game": g, "eval_score": score, "ci_low": low, "ci_high": high, name: n,
                     "train_return": train_returns.get(g, math.nan)})
    agg = metrics.aggregate(normed) if normed else {}
    return rows, {f"{name}_{k}": v for k, v in agg.items()}


def format_table(rows: list[dict], aggregates: dict[str, float]) -> str:
    if not rows:
        return "(no results)"
    name = [k for k in rows[0] if k in ("hns", "ens")][0]
    width = 81
    lines = [f"{'game':<16} {'eval score':>10} {'95% CI over episodes':>20} {name.upper():>9} "
             f"{'teacher train return':>21}", "-" * width]
    for r in rows:
        low, high = r.get("ci_low", math.nan), r.get("ci_high", math.nan)
        ci = f"[{low:.2f}, {high:.2f}]" if math.isfinite(low) else "-"
        lines.append(f"{r['game']:<16} {r['eval_score']:>10.2f} {ci:>20} {100 * r[name]:>8.1f}% "
                     f"{r['train_return']:>21.2f}")
    lines.append("-" * width)
    for k, v in aggregates.items():
        lines.append(f"{k.upper():<16} {100 * v:>41.1f}%")
    return "\n".join(lines)


def write_csv(path: str | Path, rows: list[dict]) -> Path:
    """``rows`` as CSV at ``path``, written atomically (``byot_ray.files``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return write_atomic(path, text.getvalue())


def recovery_metrics(student: dict[str, float], expert: dict[str, float], norm: str,
                     games: list[str]) -> dict[str, float]:
    """Per game and mean: student / expert on raw scores, and on normalised scores.
    A game whose expert scores 0 (or its normalised score is 0) has no ratio: left out."""
    normalise = normalizer(games)
    out, raw, normed = {}, [], []
    for g in games:
        if g not in student or g not in expert:
            continue
        if expert[g] != 0:
            out[f"eval/recovery/{g}"] = student[g] / expert[g]
            raw.append(out[f"eval/recovery/{g}"])
        e_norm = normalise(g, expert[g])
        if e_norm != 0:
            out[f"eval/recovery_{norm}/{g}"] = normalise(g, student[g]) / e_norm
            normed.append(out[f"eval/recovery_{norm}/{g}"])
    if raw:
        out["eval/recovery_mean"] = sum(raw) / len(raw)
    if normed:
        out[f"eval/recovery_{norm}_mean"] = sum(normed) / len(normed)
    return out
