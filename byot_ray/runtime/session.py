"""One training run from start to end, put together from the parts that do each job:

* the run folder (``run_folder``: which run this is, resume or new, its lock);
* Ray (``placement.RunPlacement``: the resource plan, the placement group, the actors,
  waiting for a phase's calls);
* what is logged (``run_tracking.RunTracking``: MLflow and the Ray dashboard's metrics);
* checkpoints and the restore of the central actor (``run_checkpoints.RunCheckpoints``).

The loop (``byot_ray.algorithms.loop``) drives the iterations; an algorithm
(``byot_ray.algorithms.*``) decides what the actors do in one, seeing the run through a
``RunContext`` (``context()``).
"""

from __future__ import annotations

import json
import sys

import torch
import yaml

from byot_ray.algorithms.base import RunContext
from byot_ray.config import Config, ConfigError
from byot_ray.envs import UnknownGameError, resolve_games
from byot_ray.files import write_atomic
from byot_ray.learning.checkpoint import RunState, load_latest, set_rng_state
from byot_ray.learning.model_setup import ModelShape, make_model
from byot_ray.learning.models import cpp_compiler
from byot_ray.redaction import redact
from byot_ray.reporting.scoring import format_table, norm_name, normalizer, results_rows, write_csv
from byot_ray.runtime.connect import probe
from byot_ray.runtime.dashboard_metrics import RunMetrics
from byot_ray.runtime.placement import RunPlacement
from byot_ray.runtime.run_checkpoints import RunCheckpoints
from byot_ray.runtime.run_folder import check_resumed_config, mark_done, open_run_dir, run_base_name
from byot_ray.runtime.run_tracking import RunTracking
from byot_ray.runtime.runlock import RunLock
from byot_ray.runtime.tracking import Tracker, public_config, require_run, tracking_uri, ui_hint


class RunSession:
    """``with RunSession(cfg, path, algorithm) as s:`` sets up a run (or resumes it) with
    the actors ``algorithm`` (a class of ``byot_ray.algorithms``) declares, and
    ``s.finish()`` prints and stores the results."""

    def __init__(self, cfg: Config, config_path: str | None, algorithm, wait: bool = False):
        self.cfg, self.config_path, self.algorithm = cfg, config_path, algorithm
        self.wait = wait  # for the run folder's lock, if another process holds it
        self.lock: RunLock | None = None
        self.placement: RunPlacement | None = None
        self.tracking: RunTracking | None = None
        self.checkpoints: RunCheckpoints | None = None
        self.inputs = None  # what the algorithm's load_inputs read

    def __enter__(self) -> "RunSession":
        cfg = self.cfg
        try:
            self.games = resolve_games(cfg.suite, cfg.games)
        except ValueError as exc:  # e.g. Atari mixed with MinAtar (an unknown game is its own error)
            if isinstance(exc, UnknownGameError):
                raise
            raise ConfigError(f"games: {exc}") from None
        self.norm = norm_name(self.games)
        normalizer(self.games)  # fail now, not after training, if a reference score is missing
        try:
            self.shape = ModelShape.for_games(cfg, self.games)
        except ValueError as exc:  # e.g. Atari mixed with MinAtar
            raise ConfigError(f"games: {exc}") from None
        self.inputs = self.algorithm.load_inputs(cfg, self.games)  # e.g. offline_pd's experts, before Ray
        try:  # the network must take these observations: say so before Ray starts
            make_model(cfg, self.shape)
        except ValueError as exc:
            raise ConfigError(f"model.kind: {exc}") from None
        if cfg.model.compile and cpp_compiler() is None:
            raise ConfigError("model.compile=true: torch.compile needs a C++ compiler (g++, or $CXX) on "
                              "the run's nodes and none was found on the driver's; install one or set "
                              "model.compile=false")
        torch.manual_seed(cfg.seed)
        self.base = run_base_name(cfg, self.config_path)
        self.run_dir, resuming, self.lock = open_run_dir(cfg, self.base, wait=self.wait, say=self.say)
        self.state, self.ckpt = RunState(), None
        public, uri = public_config(cfg), tracking_uri(cfg)
        try:
            changes = {}
            if resuming:
                self.ckpt, ckpt_path = load_latest(self.run_dir)
                if ckpt_path.name != "latest.pt":
                    self.say(f"resuming from {ckpt_path.name}: latest.pt is missing or unreadable")
                self.state = RunState(**json.loads(self.ckpt["run_state"]))
                set_rng_state(self.ckpt["rng"])
                changes = check_resumed_config(self.run_dir, public, force=cfg.checkpoint.resume == "force")
            probe(uri, "MLflow tracking server", cfg.runtime.connect_timeout_s, default_port=5000)
            if self.state.mlflow_run_id is not None:
                require_run(uri, self.state.mlflow_run_id, self.run_dir)
            self.placement = RunPlacement(cfg, self.games, self.state, self.run_dir, self.say)
            self.placement.reserve(self.algorithm.cpus_outside_plan(cfg))  # e.g. Ray Data's read tasks
            tracker = Tracker(cfg, run_id=self.state.mlflow_run_id, run_name=f"{self.base}/{self.run_dir.name}")
            self.tracking = RunTracking(tracker, RunMetrics.for_run(self.games), self.games, self.norm,
                                        self.state, self.say)
            self.state.mlflow_run_id = tracker.run_id
            tracker.set_primary_metric(f"eval/{self.norm}_iqm")
            if tracker.resumed:
                self.say(f"resuming {self.run_dir} at iteration {self.state.iteration} "
                         f"({self.state.env_steps_per_game:,} steps/game), MLflow run {tracker.run_id}")
                logged = tracker.logged_until("perf/iteration_s")
                if logged > self.state.env_steps_per_game:
                    self.say(f"iterations up to {logged:,} steps/game were logged before the crash but are "
                             "not in the checkpoint: they run again, and MLflow keeps their first values")
            if changes:  # MLflow params never change: the run's tags say what this resume changed
                tracker.tag_resume(changes, self.state.iteration)
            write_atomic(self.run_dir / "config.yaml", yaml.safe_dump(public, sort_keys=False))
            tracker.set_tags({"run_dir": str(self.run_dir), "games": " ".join(self.games),
                              "plan": self.placement.plan.describe(), "algo": cfg.algo})
            actors = self.placement.place(self.algorithm, self.shape, tag=f"byot_ray-{self.run_dir.name}")
            self.checkpoints = RunCheckpoints(self.run_dir, self.state, actors.central, self.say)
            if self.ckpt is not None:
                self.placement.get(actors.central.set_state.remote(self.ckpt))
            else:
                self.placement.get(actors.central.begin.remote())
        except BaseException:
            self.__exit__(*sys.exc_info())
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.tracking is not None and exc_type is not None:
            self.tracking.tracker.finish(status="FAILED")  # a resume re-opens it
            self.tracking = None
        if self.placement is not None:
            self.placement.close()
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    @property
    def actors(self):
        return self.placement.actors

    @staticmethod
    def say(text: str) -> None:
        print(f"[byot_ray] {redact(text)}", flush=True)

    def context(self) -> RunContext:
        """What the algorithm sees of this run."""
        return RunContext(cfg=self.cfg, games=self.games, norm=self.norm, run_dir=self.run_dir, inputs=self.inputs,
                          per_game=self.actors.per_game, central=self.actors.central, state=self.state,
                          gather=self.placement.gather, get=self.placement.get, say=self.say,
                          log_metrics=self.tracking.log_metrics, last_eval=lambda: self.tracking.last_eval)

    # ----------------------------------------------------------------- the end

    def finish(self) -> dict:
        tracking, tracker = self.tracking, self.tracking.tracker
        rows, agg = results_rows(self.games, self.state.eval_scores, self.state.train_returns,
                                 self.state.eval_ci)
        self.say(f"results after {self.state.env_steps_per_game:,} env steps per game "
                 f"({self.state.iteration} iterations):\n{format_table(rows, agg)}\n")
        csv_path = write_csv(self.run_dir / "results.csv", rows)
        episodes_path = self.run_dir / "evaluation.json"  # every episode's score of the last evaluation
        if tracking.last_eval is not None:
            write_atomic(episodes_path, json.dumps(tracking.last_eval, indent=1) + "\n")
        for p in (self.run_dir / "config.yaml", csv_path, episodes_path, self.run_dir / "latest.pt"):
            if p.exists():
                tracker.log_artifact(p)
        tracker.finish()
        # only now: a run that stops before its MLflow run is ended is resumed and ends it
        mark_done(self.run_dir)
        self.say(f"run folder {self.run_dir}; MLflow run {tracker.run_id} at {redact(tracker.uri)}")
        report_dir = tracking.write_report(self.run_dir / "report") if self.cfg.mlflow.report else None
        self.say(ui_hint(tracker.uri, tracker.run.info.experiment_id))
        out = {"rows": rows, "aggregates": agg, "run_dir": str(self.run_dir),
               "mlflow_run_id": tracker.run_id, "iterations": self.state.iteration,
               "env_steps_per_game": self.state.env_steps_per_game, "tracking_uri": redact(tracker.uri),
               "report_dir": str(report_dir) if report_dir else None}
        self.tracking = None
        return out


__all__ = ["RunSession"]
