"""The report command and its tables: the per-game table of one or several MLflow runs
in the layout of the paper's Tables VI/VII, and the figures of ``byot_ray.reporting.analysis``::

    python -m byot_ray.report --run-id ID [--run-id ID2 ...] [--experiment NAME]
                              [--tracking-uri URI] --out DIR

(``--expert-run ID``: MinAtar's ENS against those expert runs) writes ``per_game.md``/``per_game.csv``
(paper Tables VI/VII layout) and the figures into DIR, and logs them as artifacts (``report/``) of
each run. Normalised scores and the end-of-run results table are ``byot_ray.reporting.scoring``'s.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from byot_ray.reporting import analysis, metrics, references
from byot_ray.reporting.analysis import ReportError
from byot_ray.reporting.scoring import norm_name, write_csv

__all__ = ["per_game_table", "per_game_markdown", "results_table", "write_report", "main"]


# ----------------------------------------------------------------------------- the report

#: The paper's methods beside ours (Table VII online, Table VI offline), then its PPO experts.
PAPER_BASELINES = ("online_byot", "pcgrad_a2c", "mt_impala", "offline_byot", "mgdt", "scaled_ql")
#: Files a report writes, in the order they are made.
REPORT_FILES = ("per_game.md", "per_game.csv", "aggregates.png", "settings.png", "per_game.png", "curves.png",
                "profile.png", "performance_profile.png")


def _reference_columns(games: list[str], expert: dict[str, float] | None = None
                       ) -> dict[str, dict[str, float]]:
    """{column: {game: raw score}}: Atari the paper's columns (Tables VI/VII), human and
    random; MinAtar the random and single-game PPO expert references ENS is made of
    (``expert``: the experts of ``--expert-run``, else ``references.minatar_expert``)."""
    if norm_name(games) == "ens":
        return {"random": references.minatar_reference_scores("random"),
                "PPO expert (ours)": expert or references.minatar_expert(games)[0]}
    cols: dict[str, dict[str, float]] = {}
    for column in (*PAPER_BASELINES, "ppo_expert"):
        paper = references.paper_scores(column)
        cols[f"paper {column}"] = {g: paper[k] for g in games
                                   if (k := _canonical(g)) in paper}
    table = references.human_random_table()
    cols["human"] = {g: table[k][0] for g in games if (k := _canonical(g)) in table}
    cols["random"] = {g: table[k][1] for g in games if (k := _canonical(g)) in table}
    return cols


def _canonical(game: str) -> str:
    try:
        return references.canonical_game(game)
    except KeyError:
        return game


def per_game_table(runs) -> list[dict]:
    """Rows of the per-game table (one per game, then one per aggregate), in the layout
    of the paper's Tables VI/VII: per run its result (``RunRecord.score``: the final replay
    where logged, else the last evaluation), the 95% interval over episodes as logged in MLflow, and the normalised score recomputed from the score with
    the report's one normaliser (``RunRecord.normalised``); then the reference columns.
    ``runs``: ``byot_ray.reporting.analysis.RunRecord`` of one suite (``analysis.load_runs``)."""
    games, name = runs[0].games, runs[0].norm
    refs = _reference_columns(games, runs[0].expert_reference)
    rows = []
    for g in games:
        row: dict = {"game": g}
        for r in runs:
            row[f"{r.label} score"] = r.score(g)
            row[f"{r.label} ci_low"], row[f"{r.label} ci_high"] = r.score_ci(g)
            row[f"{r.label} {name}"] = r.normalised(g)
        for col, values in refs.items():
            row[col] = values.get(g, math.nan)
        rows.append(row)
    norm = runs[0].normalizer()
    for stat in metrics.AGGREGATES:
        row = {k: math.nan for k in rows[0]}
        row["game"] = f"{name.upper()} {stat}"
        for r in runs:
            row[f"{r.label} {name}"] = r.aggregate(stat)
        for col, values in refs.items():  # a reference's aggregate, where it has every game
            if col.startswith("paper ") and len(values) == len(games):
                row[col] = metrics.aggregate({g: norm(g, values[g]) for g in games})[stat]
        rows.append(row)
    return rows


def per_game_markdown(runs, rows: list[dict]) -> str:
    """Markdown of :func:`per_game_table`: per run "score [95% CI]" and the normalised
    score in %, the references as numbers; aggregate rows in % (a reference's aggregate
    is its normalised score over the same games)."""
    name = runs[0].norm
    ref_cols = [k for k in rows[0] if k != "game" and not any(k.startswith(f"{r.label} ") for r in runs)]
    head = ["game"] + [h for r in runs for h in (f"{r.label} score [95% CI]", f"{r.label} {name.upper()}")] \
        + ref_cols
    if name == "hns":
        formula = "HNS = (score - random) / (human - random)"
    elif runs[0].expert_reference:
        formula = ("ENS = (score - random) / (PPO expert - random), the PPO expert being the mean "
                   "score of the expert runs given with --expert-run")
    else:
        formula = ("ENS = (score - random) / (PPO expert - random), the PPO expert being "
                   + references.minatar_expert(runs[0].games)[1])
    replays = sorted({int(r.metrics[f"{analysis.FINAL_PREFIX}/episodes"]) for r in runs if r.scored_by == "final"})
    scored = ("last evaluation of each run" if not replays else
              f"each run's final policy played again for {'/'.join(map(str, replays))} games per game"
              + ("" if len(replays) == 1 and all(r.scored_by == "final" for r in runs)
                 else " where it was, else its last evaluation"))
    lines = [f"Per-game results ({runs[0].suite}; {scored}; {formula}; "
             "normalised scores recomputed from the raw scores with this one reference)",
             "", "| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]

    def num(v):
        return "-" if v is None or not math.isfinite(v) else f"{v:,.1f}"

    def pct(v):
        return "-" if v is None or not math.isfinite(v) else f"{100 * v:.1f}%"

    for row in rows:
        aggregate_row = row["game"].startswith(f"{name.upper()} ")
        cells = [f"**{row['game']}**" if aggregate_row else row["game"]]
        for r in runs:
            if aggregate_row:
                cells.append("")
            else:
                lo, hi = row[f"{r.label} ci_low"], row[f"{r.label} ci_high"]
                ci = f" [{num(lo)}, {num(hi)}]" if math.isfinite(lo) else ""
                cells.append(num(row[f"{r.label} score"]) + ci)
            cells.append(pct(row[f"{r.label} {name}"]))
        cells += [pct(row[c]) if aggregate_row else num(row[c]) for c in ref_cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def results_table(tracking_uri: str, run_id: str) -> str:
    """Markdown: the per-game table of one run (see :func:`per_game_markdown`)."""
    runs = analysis.load_runs(tracking_uri, [run_id])
    return per_game_markdown(runs, per_game_table(runs))


def write_report(tracking_uri: str, run_ids: list[str] | None = None, out: str | Path = "report",
                 experiment: str | None = None, log_artifacts: bool = True, reps: int = 2000,
                 expert_run_ids: list[str] | None = None) -> dict[str, Path]:
    """Write the report of the runs into ``out`` and log it as the ``report/`` artifacts of
    each run. Returns {file name: path}. Bad input raises ``analysis.ReportError``.
    ``expert_run_ids`` (MinAtar): normalise against these runs' mean score, not the stored
    expert reference (e.g. the experts of the same learning benchmark)."""
    runs = analysis.load_runs(tracking_uri, run_ids, experiment, expert_run_ids=expert_run_ids)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = per_game_table(runs)
    paths = {"per_game.md": out / "per_game.md", "per_game.csv": write_csv(out / "per_game.csv", rows)}
    paths["per_game.md"].write_text(per_game_markdown(runs, rows))
    figures = {"aggregates.png": lambda p: analysis.aggregates_figure(runs, p, reps=reps),
               "settings.png": lambda p: analysis.settings_figure(runs, p, reps=reps),
               "per_game.png": lambda p: analysis.per_game_figure(runs, p),
               "curves.png": lambda p: analysis.curves_figure(runs, p),
               "profile.png": lambda p: analysis.time_profile_figure(runs, p),
               "performance_profile.png": lambda p: analysis.performance_profile_figure(runs, p, reps=reps)}
    import matplotlib.pyplot as plt  # deferred: 1.6 s to import, only a report draws

    for fname, draw in figures.items():
        plt.close(draw(out / fname))
        paths[fname] = out / fname
    if log_artifacts:
        import mlflow  # deferred: 4.9 s to import, only where the report is logged

        client = mlflow.tracking.MlflowClient(tracking_uri=tracking_uri)
        for r in runs:
            client.log_artifacts(r.run_id, str(out), artifact_path="report")
    return paths


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m byot_ray.report",
        description="Per-game table (paper Tables VI/VII) and figures (Fig. 2/3, 4, 9/10, time "
                    "profile, performance profile) of byot_ray runs in MLflow, side by side.")
    p.add_argument("--run-id", action="append", default=[], help="an MLflow run id (repeat to compare)")
    p.add_argument("--experiment", help="every run of this MLflow experiment that has an evaluation")
    p.add_argument("--tracking-uri", help="MLflow store (default: $MLFLOW_TRACKING_URI, else "
                                          "sqlite:///mlruns/mlflow.db as python -m byot_ray.main writes)")
    p.add_argument("--expert-run", action="append", default=[], dest="expert_run",
                   help="MinAtar: an expert run (algo=ppo_experts; repeat for seeds) whose mean "
                        "score is the ENS expert reference, instead of the stored one")
    p.add_argument("--out", required=True, help="folder to write the report into")
    p.add_argument("--no-log", action="store_true", help="do not log the report as run artifacts")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    uri = args.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") \
        or f"sqlite:///{Path('mlruns').resolve() / 'mlflow.db'}"
    if uri.startswith("sqlite:///") and not Path(uri[len("sqlite:///"):]).exists():
        print(f"byot_ray.report: no MLflow store at {uri}", file=sys.stderr)
        return 2
    try:
        paths = write_report(uri, args.run_id, args.out, experiment=args.experiment,
                             log_artifacts=not args.no_log, expert_run_ids=args.expert_run)
    except ReportError as exc:
        print(f"byot_ray.report: {exc}", file=sys.stderr)
        return 2
    print(f"report written to {Path(args.out).resolve()}: {', '.join(paths)}")
    return 0

