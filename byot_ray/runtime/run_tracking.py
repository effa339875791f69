"""What a run logs, in one place: its MLflow run (``tracking.Tracker``) and the Ray
dashboard's metrics (``dashboard_metrics.RunMetrics``), and the metrics it composes from
the loop's results: evaluations with their normalised scores and aggregates
(``byot_ray.reporting.scoring``), the teachers' training returns, restarts and restores."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

from byot_ray.learning.checkpoint import RunState
from byot_ray.redaction import redact
from byot_ray.reporting.report import write_report
from byot_ray.reporting.scoring import results_rows
from byot_ray.runtime.dashboard_metrics import RunMetrics
from byot_ray.runtime.tracking import Tracker


class RunTracking:
    def __init__(self, tracker: Tracker, dashboard: RunMetrics | None, games: list[str], norm: str,
                 state: RunState, say: Callable[[str], None]):
        self.tracker, self.dashboard, self.games, self.norm = tracker, dashboard, games, norm
        self.state, self.say = state, say
        self.last_eval: dict | None = None  # {"step", "games": the evaluator's per-game result}
        self.instances: dict[str, str] = {}  # game -> the process that last answered for it

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """To MLflow only."""
        self.tracker.log_metrics(metrics, step)

    def log(self, metrics: dict[str, float], step: int | None = None) -> None:
        """To MLflow at ``step`` and to the run's Ray metrics (the dashboard's Metrics tab),
        where ``step`` (an iteration's env steps per game) sets ``byot_env_steps``."""
        self.tracker.log_metrics(metrics, step)
        self.observe(metrics, step)

    def observe(self, metrics: dict[str, float], step: int | None = None) -> None:
        """Hand a dict just logged to MLflow to the run's Ray metrics."""
        if self.dashboard is not None:
            self.dashboard.record(metrics, step)

    def log_eval(self, result: dict, step: int) -> None:
        """``eval/score/<game>``, ``eval/<norm>/<game>`` and the aggregates at ``step``."""
        scores = {g: r["score"] for g, r in result.items()}
        ci = {g: [r["ci_low"], r["ci_high"]] for g, r in result.items()}
        rows, agg = results_rows(self.games, scores, self.state.train_returns)
        m = {f"eval/score/{g}": s for g, s in scores.items()}
        for g, (low, high) in ci.items():
            if math.isfinite(low):  # one episode has no interval
                m[f"eval/score_ci_low/{g}"], m[f"eval/score_ci_high/{g}"] = low, high
        m.update({f"eval/{self.norm}/{r['game']}": r[self.norm] for r in rows})
        m.update({f"eval/{k}": v for k, v in agg.items()})
        m["perf/eval_s"] = sum(r["eval_s"] for r in result.values())
        self.tracker.log_metrics(m, step)
        self.observe(m)
        self.state.eval_scores, self.state.eval_ci, self.state.eval_step = scores, ci, step
        self.last_eval = {"step": step, "games": result}

    def eval_iqm(self) -> float:
        _, agg = results_rows(self.games, self.state.eval_scores, self.state.train_returns)
        return agg.get(f"{self.norm}_iqm", math.nan)

    def record_train_returns(self, teacher_metrics: list[dict]) -> dict[str, float]:
        for g, m in zip(self.games, teacher_metrics):
            if "train_return" in m:
                self.state.train_returns[g] = m["train_return"]
        return {f"train/return/{g}": v for g, v in self.state.train_returns.items()}

    def record_faults(self, game_metrics: list[dict]) -> dict[str, float]:
        """Count per-game actors that answered from a new process (Ray restarted them) and
        say so; ``fault/*`` counters for MLflow, cumulative over the run."""
        for g, m in zip(self.games, game_metrics):
            instance = m.get("instance")
            if instance is not None and self.instances.get(g) not in (None, instance):
                self.state.teacher_restarts += 1
                self.say(f"the {g} actor was restarted by Ray (restarts so far: {self.state.teacher_restarts})")
            self.instances[g] = instance
        return {"fault/teacher_restarts": self.state.teacher_restarts,
                "fault/distiller_restores": self.state.central_restores}

    def write_report(self, out: Path) -> Path | None:
        """The run's report (``byot_ray.reporting.report``) into ``out``, also logged as its ``report/``
        artifacts. A report that fails is said and does not fail the run."""
        again = (f"python -m byot_ray.report --run-id {self.tracker.run_id} "
                 f"--tracking-uri {redact(self.tracker.uri)} --out DIR")
        try:
            write_report(self.tracker.uri, [self.tracker.run_id], out)
        except Exception as exc:  # the results are already stored; the figures are extra
            self.say(f"report not written ({type(exc).__name__}: {exc}); make it later with {again}")
            return None
        self.say(f"report: {out} (per_game.md and figures; again with {again})")
        return out
