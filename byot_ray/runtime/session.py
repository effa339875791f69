"""Everything around the training loop: run folder, Ray, the resource plan, MLflow, the
actors, evaluation logging, checkpoints, restores and the final results table.

The loop (``byot_ray.algorithms.loop``) drives the iterations; an algorithm
(``byot_ray.algorithms.*``) decides what the actors do in one.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import yaml

from byot_ray.config import Config, ConfigError
from byot_ray.files import write_atomic
from byot_ray.runtime.runlock import RunLock
from byot_ray.models import cpp_compiler, native_bf16


@dataclass
class RunState:
    """What survives a crash: counters and the last results (saved in every checkpoint)."""

    iteration: int = 0
    env_steps_per_game: int = 0
    mlflow_run_id: str | None = None
    train_returns: dict[str, float] = field(default_factory=dict)
    eval_scores: dict[str, float] = field(default_factory=dict)
    eval_ci: dict[str, list[float]] = field(default_factory=dict)  # 95% interval over episodes
    eval_step: int = -1
    pending_eval_step: int | None = None  # an evaluation of the checkpointed weights was in flight
    teacher_restarts: int = 0  # per-game actors Ray restarted (seen as a new process)
    central_restores: int = 0  # times the central actor was reloaded from a checkpoint

    def done(self, cfg: Config) -> bool:
        return (self.env_steps_per_game >= cfg.env_steps_per_game
                or (cfg.max_iterations is not None and self.iteration >= cfg.max_iterations))


def run_base_name(cfg: Config, config_path: str | None) -> str:
    if cfg.mlflow.run_name:
        return cfg.mlflow.run_name
    stem = Path(config_path).stem if config_path else "config"
    return f"{stem}-{cfg.algo}-seed{cfg.seed}"


STAMP = re.compile(r"\d{8}-\d{6}-\d{6}")  # a run folder's name: its start, UTC to the microsecond


def current_run(root: Path) -> Path | None:
    """The run folder ``<root>/CURRENT`` names, if any; a ``CURRENT`` that names anything but
    a run folder of ``root`` (another path, ``..``, a damaged file) is refused naming it."""
    current = root / "CURRENT"
    if not current.exists():
        return None
    try:
        name = current.read_text().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{current}: cannot be read ({type(exc).__name__}); delete it to start a new run") from None
    if not STAMP.fullmatch(name):
        raise ConfigError(f"{current}: names {name[:80]!r}, not a run folder of {root} (a start time such as "
                          "20250101-120000-000000); delete it to start a new run")
    return root / name


def open_run_dir(cfg: Config, base: str, wait: bool = False, say=print) -> tuple[Path, bool, RunLock]:
    """The run's folder, whether it resumes an unfinished run of that name (one with a
    checkpoint), and the lock on ``<output_dir>/<base>`` the run holds until it ends
    (``runtime.runlock``: another process holding it is an error naming it, or with
    ``wait`` is waited for).

    ``<output_dir>/<base>/CURRENT`` names the active run; a finished run (``DONE``) is
    never resumed, so re-running a command after success starts a new run.
    """
    from byot_ray.runtime.checkpoint import find_latest

    root = Path(cfg.output_dir) / base
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe_file = root / f".write-test.{os.getpid()}"
        probe_file.write_text("")
        probe_file.unlink()
    except OSError as exc:
        raise ConfigError(f"output_dir: cannot write run folders under {str(root)!r} ({exc.strerror or exc})") from None
    lock = RunLock(root, wait=wait, say=say)
    try:
        run_dir = current_run(root) if cfg.checkpoint.resume else None
        if run_dir is not None and run_dir.is_dir() and not (run_dir / "DONE").exists() \
                and find_latest(run_dir) is not None:
            return run_dir, True, lock
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S-%f")
        run_dir = root / stamp
        run_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(root / "CURRENT", stamp)
    except BaseException:
        lock.release()
        raise
    return run_dir, False, lock


RELEASE_WAIT_S = 10.0  # how long release() waits for Ray to free the placement group
# keys a resumed run may change: where and how it runs, how long, not what it learns
RESUMABLE_CHANGES = ("checkpoint.", "runtime.", "env_steps_per_game", "max_iterations", "eval.overlap", "eval.spread",
                     "offline_pd.prefetch", "mlflow.tracking_uri")  # a moved store is checked to hold the run (require_run)


def check_resumed_config(run_dir: Path, config: dict, force: bool) -> dict[str, tuple]:
    """Refuse to continue a run whose saved config differs from ``config`` in a key that
    changes results (naming the keys), unless ``force``. Returns every key that differs,
    allowed or forced, as ``{key: (saved, now)}`` (the run's MLflow ``resume/*`` tags)."""
    from byot_ray.config import flatten
    from byot_ray.runtime.tracking import public_config

    saved_path = run_dir / "config.yaml"
    if not saved_path.exists():
        return {}
    try:
        saved = yaml.safe_load(saved_path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"resume: {saved_path} is damaged ({type(exc).__name__}), so the run's config cannot be "
                          "compared; start a new run with checkpoint.resume=false") from None
    if not isinstance(saved, dict):
        raise ConfigError(f"resume: {saved_path} holds no config (a {type(saved).__name__}); start a new run "
                          "with checkpoint.resume=false")
    saved, now = flatten(saved), flatten(config)
    # a key the run's byot_ray did not have yet, now at its default, is not a change: the
    # option did not exist, so the run had its default behaviour (checked by the tests of
    # each option's default)
    defaults = flatten(public_config(Config()))
    added = sorted(k for k in set(now) - set(saved) if k in defaults and now[k] == defaults[k])
    changed = sorted(k for k in set(saved) | set(now)
                     if saved.get(k) != now.get(k) and not k.startswith(RESUMABLE_CHANGES) and k not in added)
    if added:
        print(f"[byot_ray] resuming a run started before these keys existed (at their defaults now): "
              f"{', '.join(added)}", flush=True)
    if changed and not force:
        detail = ", ".join(f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in changed[:8])
        raise ConfigError(f"resume: the unfinished run {str(run_dir)!r} was started with another config "
                          f"({detail}{', ...' if len(changed) > 8 else ''}); run it with its config, "
                          "start a new run with checkpoint.resume=false, or continue anyway with "
                          "checkpoint.resume=force")
    if changed:
        print(f"[byot_ray] resume forced despite changed keys: {', '.join(changed)}", flush=True)
    return {k: (saved.get(k), now.get(k)) for k in sorted(set(saved) | set(now))
            if saved.get(k) != now.get(k) and k not in added}


class RunSession:
    """``with RunSession(cfg, path, algorithm) as s:`` sets up a run (or resumes it) with
    the actors ``algorithm`` (a class of ``byot_ray.algorithms``) declares, and
    ``s.finish()`` prints and stores the results."""

    def __init__(self, cfg: Config, config_path: str | None, algorithm, wait: bool = False):
        self.cfg, self.config_path, self.algorithm = cfg, config_path, algorithm
        self.wait = wait  # for the run folder's lock, if another process holds it
        self.lock: RunLock | None = None
        self.tracker = None
        self.dashboard = None  # the run's Ray metrics (runtime.dashboard_metrics), once Ray is up
        self.started_ray = False
        self.pg = None  # the run's placement group and actors, once placed
        self.actors = None
        self.inputs = None  # what the algorithm's load_inputs read
        self.last_eval: dict | None = None  # {"step", "games": the evaluator's per-game result}
        self.instances: dict[str, str] = {}  # game -> the process that last answered for it

    def __enter__(self) -> "RunSession":
        import ray
        import torch

        from byot_ray.envs import UnknownGameError, resolve_games
        from byot_ray.report import norm_name, normalizer
        from byot_ray.runtime.actors import Actors
        from byot_ray.runtime.connect import alive_nodes, connect_ray, probe
        from byot_ray.runtime.dashboard_metrics import RunMetrics
        from byot_ray.runtime.checkpoint import load_latest, set_rng_state
        from byot_ray.runtime.common import ModelShape, make_model
        from byot_ray.runtime.planner import leave_cpus, plan_resources, reserve_plan
        from byot_ray.runtime.tracking import Tracker, actor_config, public_config, require_run, tracking_uri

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
        self.inputs = self.algorithm.load_inputs(cfg, self.games)  # e.g. offline's experts, before Ray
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
            self.started_ray = connect_ray(cfg)
            self.dashboard = RunMetrics.for_run(self.games)
            outside = self.algorithm.cpus_outside_plan(cfg)  # e.g. Ray Data's read tasks
            self.plan = plan_resources(leave_cpus(alive_nodes(), outside), len(self.games), cfg.runtime)
            if outside:
                self.plan.notes.append(f"{outside:g} CPU left outside the run's reservation for Ray Data's "
                                       "read tasks")
            self.pg, self.plan = reserve_plan(self.plan, cfg.runtime.placement_timeout_s, self.say)
            self.say(f"{cfg.algo} on {len(self.games)} games ({', '.join(self.games)}); "
                     f"plan: {self.plan.describe()}")
            if cfg.model.precision == "bf16" and not self.plan.distiller.num_gpus and not native_bf16("cpu"):
                self.plan.notes.append("model.precision=bf16 on a CPU without native bfloat16 (AMX or "
                                       "AVX512-BF16 on this driver's node): emulated, slower than fp32")
            for note in self.plan.notes:
                self.say(f"note: {note}")
            self.tracker = Tracker(cfg, run_id=self.state.mlflow_run_id,
                                   run_name=f"{self.base}/{self.run_dir.name}")
            self.state.mlflow_run_id = self.tracker.run_id
            self.tracker.set_primary_metric(f"eval/{self.norm}_iqm")
            if self.tracker.resumed:
                self.say(f"resuming {self.run_dir} at iteration {self.state.iteration} "
                         f"({self.state.env_steps_per_game:,} steps/game), MLflow run {self.tracker.run_id}")
                logged = self.tracker.logged_until("perf/iteration_s")
                if logged > self.state.env_steps_per_game:
                    self.say(f"iterations up to {logged:,} steps/game were logged before the crash but are "
                             "not in the checkpoint: they run again, and MLflow keeps their first values")
            if changes:  # MLflow params never change: the run's tags say what this resume changed
                self.tracker.tag_resume(changes, self.state.iteration)
            write_atomic(self.run_dir / "config.yaml", yaml.safe_dump(public, sort_keys=False))
            self.tracker.set_tags({"run_dir": str(self.run_dir), "games": " ".join(self.games),
                                   "plan": self.plan.describe(), "algo": cfg.algo})
            self.actors = Actors(actor_config(cfg), self.games, self.shape, self.plan, self.pg,
                                 tag=f"byot_ray-{self.run_dir.name}", algorithm=self.algorithm)
            self.actors.wait_ready(cfg.runtime.placement_timeout_s + 120)
            if self.ckpt is not None:
                ray.get(self.actors.central.set_state.remote(self.ckpt))
            else:
                ray.get(self.actors.central.begin.remote())
        except BaseException:
            self.__exit__(*sys.exc_info())
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.tracker is not None and exc_type is not None:
            self.tracker.finish(status="FAILED")  # a resume re-opens it
            self.tracker = None
        if self.started_ray:
            import ray

            ray.shutdown()  # the run's actors and placement group go with it
            self.started_ray = False
        elif self.actors is not None or self.pg is not None:
            try:
                self.release()
            except Exception as e:  # noqa: BLE001 - never hide why the run ended
                self.say(f"could not give back the run's actors and placement group: {e!r}")
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def release(self) -> None:
        """Give back what the run holds on a Ray it joined (a notebook's, a test's, a
        cluster's), so that the next run there can place its own: its actors and its
        placement group (named ``byot_ray``: a second one by that name is refused)."""
        from ray.util.placement_group import placement_group_table, remove_placement_group

        if self.actors is not None:
            self.actors.kill()
            self.actors = None
        if self.pg is not None:
            remove_placement_group(self.pg)
            # Ray removes it asynchronously: wait (briefly) until its CPUs are free again, or
            # a job started right after this one finds none available
            deadline = time.monotonic() + RELEASE_WAIT_S
            while placement_group_table(self.pg).get("state") != "REMOVED" and time.monotonic() < deadline:
                time.sleep(0.05)
            self.pg = None

    @staticmethod
    def say(text: str) -> None:
        from byot_ray.runtime.connect import redact

        print(f"[byot_ray] {redact(text)}", flush=True)

    def observe(self, metrics: dict[str, float], step: int | None = None) -> None:
        """Hand a dict just logged to MLflow to the run's Ray metrics (the dashboard's
        Metrics tab); ``step`` (an iteration's env steps per game) sets ``byot_env_steps``."""
        if self.dashboard is not None:
            self.dashboard.record(metrics, step)

    # ----------------------------------------------------------------- logging

    def log_eval(self, result: dict, step: int) -> None:
        """``eval/score/<game>``, ``eval/<norm>/<game>`` and the aggregates at ``step``."""
        from byot_ray.report import results_rows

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
        from byot_ray.report import results_rows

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

    def gather(self, refs: list) -> list:
        """``ray.get(refs)`` of a phase's per-game calls, watching the placement group. A
        killed worker is restarted by Ray in its bundle and its task retried; a lost node's
        bundles are placed again by Ray on a node with room, and their actors restart
        there. While no node has room, say so and wait at most ``runtime.node_wait_s``, then
        stop (``NodeLost``): the last checkpoint stays, and the same command resumes. Calls
        not all answered within ``runtime.phase_timeout_s`` while the group is whole (a hung
        call) stop the run too (``PhaseTimeout``), naming the games whose actors it waited for."""
        import ray
        from ray.util.placement_group import placement_group_table

        from byot_ray.runtime.planner import NodeLost, PhaseTimeout

        wait_s, deadline = self.cfg.runtime.node_wait_s, None
        phase_s = self.cfg.runtime.phase_timeout_s
        give_up = time.monotonic() + phase_s
        while True:
            _, pending = ray.wait(refs, num_returns=len(refs), timeout=min(5.0, wait_s, phase_s))
            if not pending:
                return ray.get(refs)
            state = placement_group_table(self.pg).get("state")
            if state == "CREATED" and time.monotonic() > give_up:
                names = [self.games[i] if len(refs) == len(self.games) else f"call {i}"
                         for i, ref in enumerate(refs) if ref in pending]
                raise PhaseTimeout(
                    f"the per-game actors of {', '.join(names)} did not answer within runtime.phase_timeout_s="
                    f"{phase_s:g} s while the placement group was whole (a hung call, e.g. a read that never "
                    f"ends). The run stopped at iteration {self.state.iteration}; its last checkpoint is in "
                    f"{self.run_dir}: run the same command again to resume it")
            if state == "CREATED":
                if deadline is not None:
                    self.say("the placement group is whole again: the lost actors were placed on other nodes")
                deadline = None
                continue
            now = time.monotonic()
            if deadline is None:
                deadline = now + wait_s
                self.say(f"a node holding part of the run's placement group is gone (state {state}); "
                         f"waiting up to {wait_s:g} s (runtime.node_wait_s) for a node with room "
                         f"for its actors ({self.plan.describe()})")
            elif now > deadline:
                raise NodeLost(
                    f"no node took the lost actors within runtime.node_wait_s={wait_s:g} s (placement group "
                    f"{state}). The run stopped at iteration {self.state.iteration}; its last checkpoint is in "
                    f"{self.run_dir}: add nodes and run the same command again to resume it")

    def checkpoint(self, extra: dict | None = None) -> None:
        """The central actor's state (student + optimizer) plus counters, atomically."""
        import ray

        from byot_ray.runtime.checkpoint import rng_state, save_checkpoint

        from byot_ray.runtime.common import StudentLost

        try:
            central = ray.get(self.actors.central.get_state.remote())
        except (ray.exceptions.RayActorError, StudentLost):
            # it died after its phase: its next call fails too, and the loop then restores
            # the previous checkpoint (restore_central), so nothing half-saved is written
            self.say("checkpoint skipped: the central actor died; it is restored at its next call")
            return
        save_checkpoint(self.run_dir, {**central, **(extra or {}), "iteration": self.state.iteration,
                                       "env_steps_per_game": self.state.env_steps_per_game,
                                       "rng": rng_state(), "mlflow_run_id": self.state.mlflow_run_id,
                                       "run_state": json.dumps(self.state.__dict__)})

    # errors that mean the central actor lost its state (then: restore_central)
    @property
    def central_lost(self) -> tuple[type[BaseException], ...]:
        import ray

        from byot_ray.runtime.common import StudentLost

        return (ray.exceptions.RayActorError, StudentLost)

    def restore_central(self, exc: Exception):
        """The central actor died mid-phase: Ray restarted it empty, so reload the last
        checkpoint into it and roll the counters back to that checkpoint. Returns the
        restored student's weights (an object reference)."""
        import ray

        from byot_ray.runtime.checkpoint import load_latest

        self.say(f"the central actor failed ({type(exc).__name__}); restoring the last checkpoint")
        found = load_latest(self.run_dir)
        if found is None:
            raise RuntimeError("the central actor failed before the first checkpoint") from exc
        ckpt, _ = found
        deadline = time.monotonic() + 180
        while True:  # Ray is restarting it: calls fail as "unavailable" until it is back
            try:
                ray.get(self.actors.central.set_state.remote(ckpt))
                break
            except ray.exceptions.ActorUnavailableError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        saved = json.loads(ckpt["run_state"])
        self.state.iteration, self.state.env_steps_per_game = saved["iteration"], saved["env_steps_per_game"]
        self.state.central_restores += 1
        self.say(f"restored the central actor at iteration {self.state.iteration} "
                 f"(restores so far: {self.state.central_restores}); iterations after it run again, and "
                 "MLflow keeps the values they logged first")
        return self.actors.central.weights.remote()

    # ----------------------------------------------------------------- the end

    def write_report(self) -> Path | None:
        """The run's report (``byot_ray.report``) into ``<run folder>/report``, also logged as
        its ``report/`` artifacts. A report that fails is said and does not fail the run."""
        from byot_ray.report import write_report
        from byot_ray.runtime.connect import redact

        out = self.run_dir / "report"
        again = (f"python -m byot_ray.report --run-id {self.tracker.run_id} "
                 f"--tracking-uri {redact(self.tracker.uri)} --out DIR")
        try:
            write_report(self.tracker.uri, [self.tracker.run_id], out)
        except Exception as exc:  # the results are already stored; the figures are extra
            self.say(f"report not written ({type(exc).__name__}: {exc}); make it later with {again}")
            return None
        self.say(f"report: {out} (per_game.md and figures; again with {again})")
        return out

    def finish(self) -> dict:
        from byot_ray.report import format_table, results_rows, write_csv
        from byot_ray.runtime.connect import redact
        from byot_ray.runtime.tracking import ui_hint

        rows, agg = results_rows(self.games, self.state.eval_scores, self.state.train_returns,
                                 self.state.eval_ci)
        self.say(f"results after {self.state.env_steps_per_game:,} env steps per game "
                 f"({self.state.iteration} iterations):\n{format_table(rows, agg)}\n")
        csv_path = write_csv(self.run_dir / "results.csv", rows)
        episodes_path = self.run_dir / "evaluation.json"  # every episode's score of the last evaluation
        if self.last_eval is not None:
            write_atomic(episodes_path, json.dumps(self.last_eval, indent=1) + "\n")
        for p in (self.run_dir / "config.yaml", csv_path, episodes_path, self.run_dir / "latest.pt"):
            if p.exists():
                self.tracker.log_artifact(p)
        self.tracker.finish()
        # only now: a run that stops before its MLflow run is ended is resumed and ends it
        write_atomic(self.run_dir / "DONE", datetime.now(timezone.utc).isoformat())
        self.say(f"run folder {self.run_dir}; MLflow run {self.tracker.run_id} at {redact(self.tracker.uri)}")
        report_dir = self.write_report() if self.cfg.mlflow.report else None
        self.say(ui_hint(self.tracker.uri, self.tracker.run.info.experiment_id))
        out = {"rows": rows, "aggregates": agg, "run_dir": str(self.run_dir),
               "mlflow_run_id": self.tracker.run_id, "iterations": self.state.iteration,
               "env_steps_per_game": self.state.env_steps_per_game, "tracking_uri": redact(self.tracker.uri),
               "report_dir": str(report_dir) if report_dir else None}
        self.tracker = None
        return out
