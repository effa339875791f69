"""Read byot_ray runs from MLflow and draw the paper's figures.

One home for reading runs and for figures; the tables and the ``python -m
byot_ray.report`` command that writes them all are in ``byot_ray.reporting.report``, and
``notebooks/analysis.ipynb`` calls the same functions interactively.

* :func:`load_runs`: runs by id or by experiment, as :class:`RunRecord` (bad input is a
  :class:`ReportError` naming it);
* :func:`aggregates_figure`: IQM, median, mean, capped mean with 95% intervals (Fig. 2/3);
* :func:`per_game_figure`: normalised score per game against the experts (Fig. 4);
* :func:`curves_figure`: per game, the teachers' training return and the student's
  evaluation score on two y-axes, and the aggregate curve (Fig. 9/10);
* :func:`time_profile_figure`: time per iteration by phase;
* :func:`performance_profile_figure`: fraction of games above each normalised score
  (rliable's performance profile);
* :func:`bars_and_curves_figure`: from plain numbers (a benchmark's results, no MLflow
  store needed): one aggregate per method as bars with intervals beside each game's
  evaluation curves with their spread over seeds (:func:`seed_band`).

Plain helpers for results kept outside MLflow (a benchmark's cache): :func:`metric_histories`
(a run's curves, one value per step), :func:`seed_band`, :func:`mean_over_runs`,
:func:`expert_reference` (same-budget experts with the stored expert where they are not
above random) and :func:`markdown_table`.

Every figure gives a method (``algo``) the same colour (:func:`method_color`).
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from byot_ray.redaction import redact
from byot_ray.reporting import metrics, references
from byot_ray.reporting.scoring import norm_name, normalizer

#: One colour per method, the same in every figure (paper methods as ``paper:<column>``).
METHOD_COLORS = {
    "byot": "#d62728", "offline": "#9467bd", "centroid": "#8c564b", "multitask_ppo": "#1f77b4",
    "pcgrad": "#2ca02c", "ppo_experts": "#7f7f7f",
    "paper:online_byot": "#ff9896", "paper:offline_byot": "#c5b0d5", "paper:pcgrad_a2c": "#98df8a",
    "paper:mt_impala": "#aec7e8", "paper:mgdt": "#dbdb8d", "paper:scaled_ql": "#9edae5",
    "paper:ppo_expert": "#000000", "expert": "#000000",
}
_SPARE_COLORS = ["#e377c2", "#bcbd22", "#17becf", "#ff7f0e"]
#: Runs of one method are told apart by these (bars) and line styles (curves).
_HATCHES = ["", "//", "..", "xx", "\\\\", "++"]
_LINESTYLES = ["-", "--", ":", "-."]
#: Settings of one algo side by side (an ablation's variants) get these, one each.
_SETTING_COLORS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
                   "#bcbd22", "#7f7f7f"]
NORM_LABEL = {"hns": "human-normalised score (%)", "ens": "expert-normalised score (%)"}
PERF_PARTS = (("perf/finetune_s", "fine-tuning"), ("perf/ship_s", "shipping"),
              ("perf/distill_s", "distillation"))


class ReportError(ValueError):
    """Input a report cannot be made from (unknown run, empty experiment, no evaluation)."""


def method_color(method: str) -> str:
    if method in METHOD_COLORS:
        return METHOD_COLORS[method]
    return _SPARE_COLORS[sum(map(ord, method)) % len(_SPARE_COLORS)]


# ----------------------------------------------------------------------------- reading


def _client(tracking_uri: str):
    import mlflow  # deferred: 4.9 s to import (measured), only where runs are read

    return mlflow.tracking.MlflowClient(tracking_uri=tracking_uri)


@dataclass
class RunRecord:
    """One MLflow run as the report sees it: the last value of every metric, the games,
    and (from the ``evaluation.json`` artifact) every episode of the last evaluation. A run
    whose final policy was played again after training is scored by that replay
    (:attr:`scored_by`), and then has no episodes here (the artifact is the last evaluation's).

    Normalised scores are recomputed here from the raw scores (:meth:`score`) with one
    normaliser for every run of a report (``normalize``; default: the stored references),
    never read from the ``eval/<norm>/*`` a run logged: a run logged its ENS against the
    reference of its day, and runs of different days must be compared on one reference."""

    tracking_uri: str
    run_id: str
    run_name: str
    algo: str
    games: list[str]
    metrics: dict[str, float]
    params: dict[str, str]
    episodes: dict[str, list[float]] | None = None  # game -> raw episode scores (last eval)
    label: str = ""
    index_in_method: int = 0  # k-th run of the same algo in this report (hatch / line style)
    normalize: Callable[[str, float], float] | None = None  # (game, raw score) -> normalised
    expert_reference: dict[str, float] | None = None  # MinAtar experts of --expert-run, if given
    _histories: dict = field(default_factory=dict, repr=False)

    @property
    def norm(self) -> str:
        return norm_name(self.games)

    @property
    def setting(self) -> str:
        """What the seeds of one setting share: the run name without its ``-seed<k>`` (and
        ``/<n>``), so two variants of one algo (e.g. N_D = 100 and 300) stay apart. The
        learning benchmark's names carry their settings' digest after the seed
        (``<method>-seed<k>-<digest>``): it stays, and one setting's seeds group."""
        return re.sub(r"-seed\d+(?=-[0-9a-f]+$|$)", "", self.run_name.split("/")[0])

    @property
    def suite(self) -> str:
        """The suite of ``suites.csv`` with exactly these games, else kind + game list."""
        for name, games in references._suites().items():
            if sorted(games) == sorted(self.games):
                return name
        kind = "atari" if self.norm == "hns" else "minatar"
        return f"{kind}[{' '.join(self.games)}]"

    def history(self, key: str) -> tuple[list[int], list[float]]:
        """``(steps, values)`` of one metric, in step order."""
        if key not in self._histories:
            self._histories[key] = history(self.tracking_uri, self.run_id, key)
        return self._histories[key]

    def normalizer(self) -> Callable[[str, float], float]:
        """The report's normaliser for this run (the stored references unless load_runs set one)."""
        if self.normalize is None:
            self.normalize = normalizer(self.games)
        return self.normalize

    @property
    def scored_by(self) -> str:
        """Which evaluation the run's result is: ``"final"`` where its final policy was played
        again after training (:func:`log_final_evaluation`, more games than the last
        evaluation and what the learning benchmark's JSON scores), else ``"eval"``."""
        return FINAL_PREFIX if f"{FINAL_PREFIX}/episodes" in self.metrics else "eval"

    def score(self, game: str) -> float:
        """The run's result on ``game`` (:attr:`scored_by`); NaN if not evaluated."""
        return self.metrics.get(f"{self.scored_by}/score/{game}", math.nan)

    def score_ci(self, game: str) -> tuple[float, float]:
        """The 95% interval over episodes of :meth:`score` (Student-t, as logged)."""
        return (self.metrics.get(f"{self.scored_by}/score_ci_low/{game}", math.nan),
                self.metrics.get(f"{self.scored_by}/score_ci_high/{game}", math.nan))

    def normalised(self, game: str) -> float:
        """The normalised :meth:`score` of ``game`` (NaN if not evaluated)."""
        score = self.score(game)
        return math.nan if math.isnan(score) else self.normalizer()(game, score)

    def aggregate(self, stat: str) -> float:
        """The last evaluation's aggregate (``metrics.AGGREGATES``) over every game; NaN
        while a game has no evaluation."""
        normed = {g: self.normalised(g) for g in self.games}
        if any(math.isnan(v) for v in normed.values()):
            return math.nan
        return metrics.aggregate(normed)[stat]

    def aggregate_history(self, stat: str) -> tuple[list[int], list[float]]:
        """``(steps, values)`` of an aggregate over training: at each step where every game
        was evaluated, recomputed from the raw scores."""
        by_step: dict[int, dict[str, float]] = {}
        for g in self.games:
            for step, value in zip(*self.history(f"eval/score/{g}")):
                by_step.setdefault(step, {}).setdefault(g, value)  # the first value per step
        steps = sorted(s for s, scores in by_step.items() if len(scores) == len(self.games))
        norm = self.normalizer()
        return steps, [metrics.aggregate({g: norm(g, v) for g, v in by_step[s].items()})[stat]
                       for s in steps]

    def normalised_episodes(self) -> dict[str, list[float]] | None:
        """{game: normalised score per episode of the last evaluation}, or None."""
        if not self.episodes or set(self.episodes) != set(self.games):
            return None
        norm = self.normalizer()
        return {g: [norm(g, s) for s in self.episodes[g]] for g in self.games}


def history(tracking_uri: str, run_id: str, key: str) -> tuple[list[int], list[float]]:
    """``(steps, values)`` of one metric, in step order."""
    ms = sorted(_client(tracking_uri).get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp))
    return [m.step for m in ms], [m.value for m in ms]


def last_value_per_step(points) -> list[list]:
    """``[[step, value], ...]`` in step order from ``(step, value, timestamp)`` points, the
    latest-logged value of each step: a resumed run logs again the iterations after its last
    checkpoint, and the redone value is the one the run went on from."""
    by_step: dict[int, float] = {}
    for step, value, _ in sorted(points, key=lambda p: p[2]):
        by_step[int(step)] = float(value)
    return [[s, by_step[s]] for s in sorted(by_step)]


def metric_histories(tracking_uri: str, run_id: str, prefixes: tuple[str, ...] = (),
                     keys: tuple[str, ...] = ()) -> dict[str, list[list]]:
    """``{key: [[step, value], ...]}`` (:func:`last_value_per_step`) of every metric of the
    run named in ``keys`` or starting with one of ``prefixes``, in key order."""
    client = _client(tracking_uri)
    names = [k for k in client.get_run(run_id).data.metrics if k.startswith(tuple(prefixes)) or k in keys]
    return {k: last_value_per_step((m.step, m.value, m.timestamp) for m in client.get_metric_history(run_id, k))
            for k in sorted(names)}


def run_games(tracking_uri: str, run_id: str) -> list[str]:
    tags = _client(tracking_uri).get_run(run_id).data.tags
    return tags.get("games", "").split()


def _episodes(client, run_id: str) -> dict[str, list[float]] | None:
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = client.download_artifacts(run_id, "evaluation.json", tmp)
            data = json.loads(Path(path).read_text())
    except Exception:  # a run still training has none yet: the intervals are then left out
        return None
    return {g: list(r["scores"]) for g, r in data.get("games", {}).items() if r.get("scores")}


def load_run(tracking_uri: str, run_id: str, require_eval: bool = True) -> RunRecord:
    from mlflow.exceptions import MlflowException  # deferred with mlflow

    client = _client(tracking_uri)
    try:
        run = client.get_run(run_id)
    except MlflowException:
        raise ReportError(f"unknown run id {run_id!r} in the store {redact(tracking_uri)}") from None
    games = run.data.tags.get("games", "").split()
    if not games:
        raise ReportError(f"run {run_id} ({run.info.run_name}) is not a byot_ray run: it has no 'games' tag")
    if require_eval and not any(f"eval/score/{g}" in run.data.metrics for g in games):
        raise ReportError(f"run {run_id} ({run.info.run_name}) has no evaluation yet")
    record = RunRecord(tracking_uri=tracking_uri, run_id=run_id, run_name=run.info.run_name or run_id,
                       algo=run.data.tags.get("algo", run.data.params.get("algo", "?")), games=games,
                       metrics=dict(run.data.metrics), params=dict(run.data.params))
    if record.scored_by == "eval":  # evaluation.json holds the last evaluation's episodes, not a replay's
        record.episodes = _episodes(client, run_id)
    return record


#: A finished run's final policy played again after training (the learning benchmark's
#: ``--final-episodes`` replay) is logged under this prefix (:func:`log_final_evaluation`);
#: where a run has it, the report scores the run by it (:meth:`RunRecord.score`).
FINAL_PREFIX = "final"


def log_final_evaluation(uri: str, run_id: str, final_eval: dict, step: int) -> None:
    """Log a finished run's final replay into its MLflow run at ``step`` (its last env step
    per game): ``final/episodes``, per game ``final/score/<game>`` with
    ``final/score_ci_low|high/<game>`` (greedy, the results' protocol) and
    ``final/sampled_score/<game>``. ``final_eval``: ``{"episodes", "per_game": {game: score
    summary}, "sampled": {game: score summary}}``. Logged again, the later values win."""
    from mlflow.entities import Metric  # deferred with mlflow

    values = {f"{FINAL_PREFIX}/episodes": final_eval["episodes"]}
    for g, v in final_eval["per_game"].items():
        for stat, key in (("score", "score"), ("ci_low", "score_ci_low"), ("ci_high", "score_ci_high")):
            values[f"{FINAL_PREFIX}/{key}/{g}"] = v[stat]
    for g, v in final_eval.get("sampled", {}).items():
        values[f"{FINAL_PREFIX}/sampled_score/{g}"] = v["score"]
    now = int(time.time() * 1000)
    metrics = [Metric(k, float(v), now, int(step)) for k, v in values.items()
               if v is not None and math.isfinite(float(v))]
    _client(uri).log_batch(run_id, metrics=metrics)


def experiment_run_ids(tracking_uri: str, experiment: str) -> list[str]:
    """Every run of an experiment, oldest first (a run without evaluation is skipped)."""
    client = _client(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise ReportError(f"no experiment named {experiment!r} in the store {redact(tracking_uri)}")
    runs = client.search_runs([exp.experiment_id], order_by=["attributes.start_time ASC"],
                              max_results=1000)
    if not runs:
        raise ReportError(f"experiment {experiment!r} has no runs")
    with_eval = [r.info.run_id for r in runs
                 if any(k.startswith("eval/score/") for k in r.data.metrics)]
    if not with_eval:
        raise ReportError(f"experiment {experiment!r} has no run with an evaluation yet")
    return with_eval


def _labels(runs: list[RunRecord]) -> None:
    """Label = the run name's base (``<config>-<algo>-seed<k>``), made unique by the id."""
    bases = [r.run_name.split("/")[0] for r in runs]
    for r, base in zip(runs, bases):
        r.label = base if bases.count(base) == 1 else f"{base} ({r.run_id[:6]})"
    seen: dict[str, int] = {}
    for r in runs:
        r.index_in_method = seen.get(r.algo, 0)
        seen[r.algo] = r.index_in_method + 1


def expert_scores(tracking_uri: str, run_ids: list[str]) -> dict[str, float]:
    """{game: mean last evaluation score} over expert runs (e.g. the ``ppo_experts`` runs of
    a learning benchmark): an ENS reference at the same budget as the runs it normalises."""
    sums: dict[str, list[float]] = {}
    for run_id in run_ids:
        run = load_run(tracking_uri, run_id)
        for g in run.games:
            if not math.isnan(run.score(g)):
                sums.setdefault(g, []).append(run.score(g))
    return {g: float(np.mean(v)) for g, v in sums.items() if len(v) == len(run_ids)}


def load_runs(tracking_uri: str, run_ids: list[str] | None = None,
              experiment: str | None = None, expert_run_ids: list[str] | None = None
              ) -> list[RunRecord]:
    """The runs of a report, refusing runs of different suites (naming them). Every run
    is normalised with one normaliser: the stored references, or for MinAtar the mean
    score of ``expert_run_ids`` as the expert reference."""
    ids = list(run_ids or [])
    if experiment:
        ids += [i for i in experiment_run_ids(tracking_uri, experiment) if i not in ids]
    if not ids:
        raise ReportError("no runs given: pass --run-id or --experiment")
    runs = [load_run(tracking_uri, i) for i in dict.fromkeys(ids)]
    suites: dict[str, list[str]] = {}
    for r in runs:
        suites.setdefault(r.suite, []).append(r.run_id[:8])
    if len(suites) > 1:
        detail = "; ".join(f"{s} (runs {', '.join(ids)})" for s, ids in suites.items())
        raise ReportError(f"runs of different suites cannot be compared: {detail}")
    games = runs[0].games
    expert = None
    if expert_run_ids:
        if norm_name(games) != "ens":
            raise ReportError("--expert-run applies to MinAtar (ENS); Atari is human-normalised")
        expert = expert_scores(tracking_uri, expert_run_ids)
        missing = [g for g in games if g not in expert]
        if missing:
            raise ReportError(f"the expert runs {', '.join(i[:8] for i in expert_run_ids)} "
                              f"have no evaluation of {', '.join(missing)}")
    try:
        norm = normalizer(games, expert=expert)
    except KeyError as exc:
        raise ReportError(str(exc.args[0])) from None
    for r in runs:
        r.normalize = norm
        r.expert_reference = expert
    _labels(runs)
    return runs


# ----------------------------------------------------------------------------- statistics


def _mean(xs) -> float:
    xs = list(xs)
    return float(sum(xs) / len(xs)) if xs else math.nan


def seed_band(histories) -> dict[str, list]:
    """Mean, min and max across runs (a method's seeds) of one curve, at the steps every run
    logged: ``{"steps", "mean", "min", "max"}``, all empty where a run has no point.
    ``histories``: per run ``[[step, value], ...]``."""
    series = [{int(s): v for s, v in h} for h in histories]
    if not series or not all(series):
        return {"steps": [], "mean": [], "min": [], "max": []}
    steps = sorted(set.intersection(*(set(s) for s in series)))
    vals = [[s[t] for s in series] for t in steps]
    return {"steps": steps, "mean": [_mean(v) for v in vals], "min": [min(v) for v in vals],
            "max": [max(v) for v in vals]}


def mean_over_runs(scores, games) -> dict[str, float]:
    """{game: mean over runs of its score}; ``scores``: per run {game: score}."""
    scores = list(scores)
    return {g: _mean(s[g] for s in scores) for g in games}


def expert_reference(same_run, random, stored) -> tuple[dict[str, float], str, list[str]]:
    """The expert of an expert-normalised score per game, from same-budget experts
    (``same_run``: {game: their mean score}): theirs where it is above ``random``, else the
    ``stored`` expert's (an ENS whose denominator is <= 0 means nothing; tiny budgets). ->
    (expert per game, ``"same_run"``, or ``"stored"`` where every game fell back, the games
    that fell back). A game without a stored expert keeps the same-budget one."""
    expert, fallback = {}, []
    for g, score in same_run.items():
        if score > random[g] or g not in stored:
            expert[g] = score
        else:
            expert[g], fallback = stored[g], fallback + [g]
    return expert, ("stored" if len(fallback) == len(same_run) else "same_run"), fallback


def markdown_table(header, rows) -> str:
    """A markdown table of cells already formatted (an empty cell stays empty)."""
    def line(cells) -> str:
        return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"

    return "\n".join([line(header), "|---" * len(header) + "|", *(line(r) for r in rows)])



def _methods_with_several_runs(runs: list["RunRecord"]) -> list[tuple[str, list["RunRecord"]]]:
    """(setting, its runs) for every setting (``RunRecord.setting``: the same run name but for
    its seed) with two runs or more: those get a per-setting estimate over their seeds."""
    return [(m, g) for m, g in setting_groups(runs).items() if len(g) >= 2]


def aggregate_estimates(runs: list[RunRecord], reps: int = 2000, seed: int = 0) -> list[dict]:
    """Per run, and per method with several runs (its seeds), each aggregate's point and
    95% interval: {"label", "method", "runs", stat: (point, lo, hi)}.

    A run: the point is the logged ``eval/<norm>_<stat>``, the interval a bootstrap over
    its evaluation episodes per game (``metrics.episode_bootstrap_ci``; NaN without the
    episodes). Several runs of one method: rliable's stratified bootstrap over runs."""
    norm = runs[0].norm
    out = []
    for r in runs:
        row = {"label": r.label, "method": r.algo, "runs": 1, "index": r.index_in_method}
        episodes = r.normalised_episodes()
        for i, stat in enumerate(metrics.AGGREGATES):
            point = r.aggregate(stat)
            lo = hi = math.nan
            if episodes:
                _, lo, hi = metrics.episode_bootstrap_ci(episodes, stat, reps=reps, seed=seed + i)
            row[stat] = (point, lo, hi)
        out.append(row)
    for method, group in _methods_with_several_runs(runs):
        scores = {g: [r.normalised(g) for r in group] for g in group[0].games}
        if any(not np.all(np.isfinite(v)) for v in scores.values()):
            continue
        ci = metrics.aggregate_with_ci(scores, reps=reps, seed=seed)
        out.append({"label": f"{method} ({len(group)} runs)", "method": group[0].algo, "runs": len(group),
                    "index": 0, **{s: (ci[s]["point"], *ci[s]["ci"]) for s in metrics.AGGREGATES}})
    return out


# ----------------------------------------------------------------------------- figures


def _plt():
    import matplotlib  # deferred: 1.6 s with pyplot (measured), only where figures are drawn

    if not _in_notebook():  # scripts and the report: files only
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred with matplotlib

    return plt


def _in_notebook() -> bool:
    return "ipykernel" in sys.modules


def _finish(fig, path):
    if path:
        fig.savefig(path, dpi=110, bbox_inches="tight")
    return fig


def aggregates_figure(runs: list[RunRecord], path: str | Path | None = None, reps: int = 2000):
    """Paper Fig. 2/3: each aggregate a panel, each run (and each method's runs together)
    a horizontal bar with its 95% interval."""
    plt = _plt()
    est = aggregate_estimates(runs, reps=reps)
    norm = runs[0].norm
    fig, axes = plt.subplots(1, 4, figsize=(13, 0.6 * len(est) + 1.8), sharey=True, squeeze=False)
    y = np.arange(len(est))[::-1]
    for ax, stat in zip(axes[0], metrics.AGGREGATES):
        for yi, e in zip(y, est):
            p, lo, hi = (100 * v for v in e[stat])
            err = None if math.isnan(lo) else [[p - lo], [hi - p]]
            ax.barh(yi, p, color=method_color(e["method"]), hatch=_HATCHES[e["index"] % len(_HATCHES)],
                    edgecolor="white", alpha=1.0 if e["runs"] == 1 else 0.75)
            if err is not None:
                ax.errorbar(p, yi, xerr=err, color="black", capsize=4, lw=1.2)
        ax.set_title(stat.replace("_", " ").replace("iqm", "IQM").capitalize()
                     if stat != "iqm" else "IQM")
        ax.set_xlabel(NORM_LABEL[norm])
        ax.axvline(100, color="gray", lw=0.8, ls=":")
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(y, [e["label"] for e in est])
    fig.suptitle(f"Aggregate {norm.upper()} over {len(runs[0].games)} games ({runs[0].suite}) "
                 "with 95% stratified-bootstrap intervals")
    fig.text(0.5, 0.01, "one run: its evaluation episodes resampled per game; a method's runs together: "
                        "runs resampled per game (rliable)", ha="center", fontsize=8, color="dimgray")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return _finish(fig, path)


def setting_groups(runs: list[RunRecord]) -> dict[str, list[RunRecord]]:
    """{setting: its runs} (:attr:`RunRecord.setting`: a method, or an ablation's variant,
    with its seeds), in the order the runs came."""
    groups: dict[str, list[RunRecord]] = {}
    for r in runs:
        groups.setdefault(r.setting, []).append(r)
    return groups


def settings_figure(runs: list[RunRecord], path: str | Path | None = None, reps: int = 2000, seed: int = 0):
    """The paper's Figures 7 and 8 for the settings the runs are (:func:`setting_groups`):
    left, each setting's IQM over its runs with rliable's 95% interval (none for one run);
    right, each setting's IQM during training, the mean over its runs with their min-max band."""
    plt = _plt()
    groups = setting_groups(runs)
    norm = runs[0].norm
    algos = [g[0].algo for g in groups.values()]
    one_each = len(set(algos)) == len(algos)  # else settings of one algo (ablation variants) get colours of their own
    fig, (bars, curves) = plt.subplots(1, 2, figsize=(13, max(3.2, 0.55 * len(groups) + 2.0)),
                                       gridspec_kw={"width_ratios": [1, 1.3]})
    y = np.arange(len(groups))[::-1]
    labels = []
    # one config digest on every name (the learning benchmark's <method>-<digest>): said once, in the title
    digests = {m.group(1) if (m := re.search(r"-([0-9a-f]{6,})$", name)) else None for name in groups}
    digest = next(iter(digests)) if len(digests) == 1 else None
    for k, (yi, (name, group)) in enumerate(zip(y, groups.items())):
        name = name[:-len(digest) - 1] if digest else name
        color = method_color(group[0].algo) if one_each else _SETTING_COLORS[k % len(_SETTING_COLORS)]
        scores = {g: [r.normalised(g) for r in group] for g in group[0].games}
        finite = all(np.all(np.isfinite(v)) for v in scores.values())
        lo = hi = math.nan
        if finite and len(group) >= 2:
            ci = metrics.aggregate_with_ci(scores, reps=reps, seed=seed)["iqm"]
            point, (lo, hi) = ci["point"], ci["ci"]
        else:
            point = metrics.aggregate(scores)["iqm"] if finite else math.nan
        bars.barh(yi, 100 * point, color=color, edgecolor="white")
        if not math.isnan(lo):
            bars.errorbar(100 * point, yi, xerr=[[100 * (point - lo)], [100 * (hi - point)]], color="black",
                          capsize=4, lw=1.2)
        label = f"{name} ({len(group)} run{'s' if len(group) > 1 else ''})"
        labels.append(label)
        band = seed_band([list(zip(*r.aggregate_history("iqm"))) for r in group])
        if band["steps"]:
            curves.plot(band["steps"], [100 * v for v in band["mean"]], color=color,
                        ls=_LINESTYLES[k % len(_LINESTYLES)], label=label)
            curves.fill_between(band["steps"], [100 * v for v in band["min"]], [100 * v for v in band["max"]],
                                color=color, alpha=0.15)
    bars.set_yticks(y, labels)
    bars.set_xlabel(f"IQM {NORM_LABEL[norm]}")
    bars.axvline(100, color="gray", lw=0.8, ls=":")
    bars.grid(axis="x", alpha=0.3)
    bars.set_title("IQM of each setting's runs, 95% interval over runs")
    curves.set_xlabel("env steps per game")
    curves.set_ylabel(f"IQM {NORM_LABEL[norm]}")
    curves.set_title("during training: mean over runs, min-max band")
    curves.grid(alpha=0.3)
    if curves.lines:
        curves.legend(fontsize=7, loc="best")
    fig.suptitle(f"Settings side by side over {len(runs[0].games)} games ({runs[0].suite})"
                 + (f", configs of digest {digest}" if digest else ""))
    fig.tight_layout()
    return _finish(fig, path)


def per_game_figure(runs: list[RunRecord], path: str | Path | None = None):
    """Paper Fig. 4: the normalised score per game, runs side by side, and the experts
    (Atari: the paper's single-game PPO experts; MinAtar: ours, 100% by definition)."""
    plt = _plt()
    games, norm = runs[0].games, runs[0].norm
    experts = {}
    if norm == "hns":
        paper = references.paper_scores("ppo_expert")
        for g in games:
            try:
                key = references.canonical_game(g)
                if key in paper:
                    experts[g] = references.human_normalized(key, paper[key])
            except KeyError:
                pass
    bars = len(runs) + (1 if experts else 0)
    height = 0.8 / bars
    fig, ax = plt.subplots(figsize=(8, max(3.0, 1.2 + len(games) * (0.25 + 0.18 * bars))))
    y = np.arange(len(games))[::-1]
    for k, r in enumerate(runs):
        ax.barh(y + (bars / 2 - k - 0.5) * height, [100 * r.normalised(g) for g in games], height,
                color=method_color(r.algo), hatch=_HATCHES[r.index_in_method % len(_HATCHES)],
                edgecolor="white", label=r.label)
    if experts:
        ax.barh(y + (bars / 2 - len(runs) - 0.5) * height, [100 * experts.get(g, np.nan) for g in games],
                height, color=method_color("paper:ppo_expert"), label="PPO expert (paper)")
        ax.set_xscale("symlog", linthresh=100)
        ax.axvline(100, color="gray", lw=0.8, ls=":", label="human")
    else:
        ax.axvline(100, color=method_color("expert"), lw=1.2, ls="--", label="single-game PPO expert")
    ax.axvline(0, color="gray", lw=0.6)
    ax.set_yticks(y, games)
    ax.set_xlabel(NORM_LABEL[norm])
    ax.set_title(f"Per-game {norm.upper()} at the last evaluation, against the experts")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=3, fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return _finish(fig, path)


def curves_figure(runs: list[RunRecord], path: str | Path | None = None):
    """Paper Fig. 9/10: per game the teachers' training return (left axis, solid) and the
    student's evaluation score (right axis, markers); last panel the aggregate IQM."""
    plt = _plt()
    games, norm = runs[0].games, runs[0].norm
    panels = len(games) + 1
    cols = min(4, panels)
    rows = math.ceil(panels / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows + 0.6), squeeze=False)
    flat = list(axes.flat)
    for ax, game in zip(flat, games):
        twin = ax.twinx()
        for r in runs:
            c, ls = method_color(r.algo), _LINESTYLES[r.index_in_method % len(_LINESTYLES)]
            s, v = r.history(f"train/return/{game}")
            ax.plot(s, v, color=c, ls=ls, alpha=0.45, lw=1.2)
            s, v = r.history(f"eval/score/{game}")
            twin.plot(s, v, color=c, ls=ls, marker="o", ms=3.5, lw=1.6)
        ax.set_title(game)
        ax.set_xlabel("env steps per game")
        ax.set_ylabel("teachers' training return", fontsize=8)
        twin.set_ylabel("student's evaluation score", fontsize=8)
    ax = flat[len(games)]
    for r in runs:
        s, v = r.aggregate_history("iqm")
        ax.plot(s, [100 * x for x in v], color=method_color(r.algo),
                ls=_LINESTYLES[r.index_in_method % len(_LINESTYLES)], marker="o", ms=3.5, label=r.label)
    ax.set_title(f"student IQM {norm.upper()}")
    ax.set_xlabel("env steps per game")
    ax.set_ylabel(NORM_LABEL[norm], fontsize=8)
    for extra in flat[panels:]:
        extra.axis("off")
    from matplotlib.lines import Line2D  # deferred with matplotlib

    handles = [Line2D([], [], color=method_color(r.algo), ls=_LINESTYLES[r.index_in_method % len(_LINESTYLES)],
                      label=r.label) for r in runs]
    life = ", episodic life" if norm == "hns" else ""
    handles += [Line2D([], [], color="gray", alpha=0.45, label=f"teachers' training return (left axis{life})"),
                Line2D([], [], color="gray", marker="o", ms=3.5, label="student's evaluation score (right axis)")]
    fig.legend(handles=handles, loc="lower center", ncol=min(4, len(handles)), fontsize=8)
    fig.suptitle("Learning curves")
    fig.tight_layout(rect=(0, 0.04 + 0.03 * math.ceil(len(handles) / 4), 1, 1))
    return _finish(fig, path)


def time_profile(run: RunRecord) -> dict[str, list[float]]:
    """Per iteration: env steps and seconds of each phase; "other" is the rest of
    ``perf/iteration_s``. Evaluation runs beside the next iteration when
    ``eval.overlap`` is on, so it is kept apart from the stacked parts."""
    steps, total = run.history("perf/iteration_s")
    out = {"steps": list(steps), "iteration": list(total)}
    parts_sum = np.zeros(len(steps))
    for key, name in PERF_PARTS:
        s, v = run.history(key)
        by_step = dict(zip(s, v))
        out[name] = [by_step.get(st, 0.0) for st in steps]
        parts_sum += np.array(out[name])
    out["other"] = list(np.maximum(np.array(total) - parts_sum, 0.0))
    s, v = run.history("perf/eval_s")
    by_step = dict(zip(s, v))
    out["evaluation"] = [by_step.get(st, math.nan) for st in steps]
    return out


def time_profile_figure(runs: list[RunRecord], path: str | Path | None = None):
    """Time per iteration, one panel per run: fine-tuning, shipping, distillation and the
    rest stacked; evaluation beside them."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 3.6), squeeze=False, sharey=True)
    colors = {"fine-tuning": "#4c72b0", "shipping": "#dd8452", "distillation": "#55a868",
              "other": "#cccccc", "evaluation": "#c44e52"}
    for ax, r in zip(axes[0], runs):
        prof = time_profile(r)
        x = np.arange(len(prof["steps"]))
        bottom = np.zeros(len(x))
        for name in [n for _, n in PERF_PARTS] + ["other"]:
            ax.bar(x - 0.2, prof[name], 0.4, bottom=bottom, color=colors[name], label=name)
            bottom += np.array(prof[name])
        overlap = r.params.get("eval.overlap", "True") == "True"
        ax.bar(x + 0.2, prof["evaluation"], 0.4, color=colors["evaluation"],
               label="evaluation" + (" (beside the next iteration)" if overlap else ""))
        top = max([*bottom, *[v for v in prof["evaluation"] if math.isfinite(v)], 0.0])
        ax.set_ylim(0, top * 1.12 if top > 0 else 1.0)
        ax.set_xticks(x, [f"{s:,}" for s in prof["steps"]], rotation=30, fontsize=7)
        ax.set_xlabel("env steps per game (end of iteration)")
        ax.set_title(f"{r.label}: {np.mean(prof['iteration']):.1f} s per iteration" if prof["iteration"]
                     else f"{r.label}: no timings logged", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("seconds")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8)
    fig.suptitle("Time per iteration by phase")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return _finish(fig, path)


def performance_profile_figure(runs: list[RunRecord], path: str | Path | None = None,
                               reps: int = 2000):
    """rliable's performance profile: the fraction of games whose normalised score is
    above tau, per run; a method with several runs gets its 95% stratified-bootstrap band."""
    plt = _plt()
    norm = runs[0].norm
    scores = {r.run_id: np.array([r.normalised(g) for g in r.games]) for r in runs}
    top = max(1.0, max(float(np.nanmax(v)) for v in scores.values()))
    bottom = min(0.0, min(float(np.nanmin(v)) for v in scores.values()))
    margin = 0.05 * (top - bottom)
    taus = np.linspace(bottom - margin, top + margin, 201)  # from 1 (every game above) down to 0
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for r in runs:
        v = scores[r.run_id]
        v = v[np.isfinite(v)]
        if v.size:
            ax.step(100 * taus, metrics.performance_profile(v, taus), where="post", color=method_color(r.algo),
                    ls=_LINESTYLES[r.index_in_method % len(_LINESTYLES)], label=r.label)
    for method, group in _methods_with_several_runs(runs):
        x = np.array([[r.normalised(g) for g in group[0].games] for r in group])
        if not np.all(np.isfinite(x)):
            continue
        lo, hi = metrics.performance_profile_ci(x, taus, reps=reps)
        ax.fill_between(100 * taus, lo, hi, step="post", color=method_color(group[0].algo), alpha=0.2,
                        label=f"{method}: 95% interval over {len(group)} runs")
    ax.set_xlabel(f"{NORM_LABEL[norm]} threshold \u03c4")
    ax.set_ylabel(f"fraction of games with {norm.upper()} > \u03c4")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Performance profile")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _finish(fig, path)


@dataclass
class MethodBars:
    """One method in :func:`bars_and_curves_figure`: its bar (an aggregate with its 95%
    interval) and per game its evaluation curve (:func:`seed_band`)."""

    label: str
    color: str
    point: float
    ci: tuple[float, float]
    curves: dict[str, dict] = field(default_factory=dict)


def bars_and_curves_figure(methods: list[MethodBars], games: list[str], random: dict[str, float],
                           expert: dict[str, float], title: str, ylabel: str,
                           path: str | Path | None = None, reference_label: str = "expert reference"):
    """Left: each method's aggregate as a bar with its 95% interval (1 = the reference, 0 =
    random). Right: each game's evaluation score over env steps, per method the mean over
    seeds shaded from min to max, with the random and reference (``expert``) scores as lines."""
    from matplotlib.gridspec import GridSpec

    plt = _plt()
    ncols = max(2, math.ceil(len(games) / 2))
    fig = plt.figure(figsize=(4.2 + 3.6 * ncols, 7.2), constrained_layout=True)
    gs = GridSpec(2, ncols + 1, figure=fig, width_ratios=[1.3] + [1] * ncols)

    ax = fig.add_subplot(gs[:, 0])
    x = range(len(methods))
    ax.bar(x, [m.point for m in methods], capsize=5, color=[m.color for m in methods], alpha=0.85,
           yerr=[[m.point - m.ci[0] for m in methods], [m.ci[1] - m.point for m in methods]])
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(list(x), [m.label for m in methods], rotation=35, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)

    for i, g in enumerate(games):
        a = fig.add_subplot(gs[i // ncols, 1 + i % ncols])
        for m in methods:
            c = m.curves.get(g) or {"steps": []}
            if not c["steps"]:
                continue
            a.plot(c["steps"], c["mean"], color=m.color, label=m.label, marker="." if len(c["steps"]) < 3 else None)
            a.fill_between(c["steps"], c["min"], c["max"], color=m.color, alpha=0.2, lw=0)
        a.axhline(random[g], color="k", ls=":", lw=0.8)
        a.axhline(expert[g], color="k", ls="--", lw=0.8)
        a.set_title(g, fontsize=10)
        a.set_xlabel("env steps per game")
        a.set_ylabel("eval score")
        a.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    if len(games) < 2 * ncols:  # a free slot: the legend
        leg = fig.add_subplot(gs[1, ncols])
        leg.axis("off")
        handles = [plt.Line2D([], [], color=m.color, label=m.label) for m in methods]
        handles.append(plt.Line2D([], [], color="k", ls=":", label="random"))
        handles.append(plt.Line2D([], [], color="k", ls="--", label=reference_label))
        leg.legend(handles=handles, loc="center", frameon=False, title="mean over seeds,\nshaded: min-max")
    else:
        fig.axes[1].legend(fontsize=7)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)  # as laid out: the constrained layout already fits the figure
    return fig


# ----------------------------------------------------------------------------- one run (notebook)


def learning_curves(tracking_uri: str, run_id: str, games: list[str] | None = None, path: str | None = None):
    """:func:`curves_figure` of one run."""
    return curves_figure([load_run(tracking_uri, run_id)], path)


def aggregate_curve(tracking_uri: str, run_id: str, norm: str | None = None, path: str | None = None):
    """Figure: the student's IQM (and median) of the normalised score over env steps."""
    plt = _plt()
    run = load_runs(tracking_uri, [run_id])[0]
    norm = norm or run.norm
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for stat, ls in (("iqm", "-"), ("median", "--")):
        s, v = run.aggregate_history(stat)
        ax.plot(s, [100 * x for x in v], marker="o", ms=3, ls=ls, label=stat.upper())
    ax.set_xlabel("env steps per game")
    ax.set_ylabel(NORM_LABEL[norm])
    ax.set_title("Student's aggregate score")
    ax.legend()
    fig.tight_layout()
    return _finish(fig, path)
