"""A run's folder: ``<output_dir>/<name>/<start stamp>/``, which run it is, and whether a
resumed run may continue with the config it is given now.

``<output_dir>/<name>/CURRENT`` names the active run; a finished run (``DONE``) is never
resumed, so re-running a command after success starts a new run. The folder holds the
run's ``config.yaml``, its checkpoints, ``results.csv`` and ``evaluation.json``.
"""

from __future__ import annotations

import os
import re
from datetime import datetime, timezone
from pathlib import Path

import yaml

from byot_ray.config import Config, ConfigError, flatten
from byot_ray.files import write_atomic
from byot_ray.learning.checkpoint import find_latest
from byot_ray.runtime.runlock import RunLock
from byot_ray.runtime.tracking import public_config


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
    ``wait`` is waited for)."""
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


# keys a resumed run may change: where and how it runs, how long, not what it learns
RESUMABLE_CHANGES = ("checkpoint.", "runtime.", "env_steps_per_game", "max_iterations", "eval.overlap", "eval.spread",
                     "offline_pd.prefetch", "mlflow.tracking_uri")  # a moved store is checked to hold the run (require_run)


def check_resumed_config(run_dir: Path, config: dict, force: bool) -> dict[str, tuple]:
    """Refuse to continue a run whose saved config differs from ``config`` in a key that
    changes results (naming the keys), unless ``force``. Returns every key that differs,
    allowed or forced, as ``{key: (saved, now)}`` (the run's MLflow ``resume/*`` tags)."""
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


def mark_done(run_dir: Path) -> None:
    """The run finished: it is never resumed (written only once its MLflow run is ended)."""
    write_atomic(run_dir / "DONE", datetime.now(timezone.utc).isoformat())
