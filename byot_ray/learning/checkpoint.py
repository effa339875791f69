"""Atomic checkpoints that load with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors and Python scalars/containers (no pickled
objects): student weights and optimizer, iteration, step counters, RNG states, the
MLflow run id. It is written to a temporary file in the same directory, fsynced and
renamed over ``latest.pt``, so a crash mid-write leaves the previous one intact.
"""

from __future__ import annotations

import os
import random
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from byot_ray.config import Config
from byot_ray.files import fsync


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


class CheckpointError(RuntimeError):
    """A checkpoint that is missing a field or cannot be read; names the file."""


LATEST = "latest.pt"
PREVIOUS = "previous.pt"
REQUIRED = ("format", "iteration", "env_steps_per_game", "student", "optimizer", "rng")
FORMAT = 1


def rng_state() -> dict[str, Any]:
    """Python, NumPy (legacy global) and torch RNG states in weights_only-safe types."""
    py = random.getstate()
    np_state = np.random.get_state()
    return {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": {"name": np_state[0], "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                  "cached_gaussian": float(np_state[4])},
        "torch": torch.get_rng_state(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["cached_gaussian"]))
    torch.set_rng_state(state["torch"])


def save_checkpoint(directory: str | Path, state: dict[str, Any]) -> Path:
    """Write ``state`` atomically as ``directory/latest.pt``; the old one becomes previous.pt."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {"format": FORMAT, **state}
    fd, tmp = tempfile.mkstemp(prefix=".ckpt-", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        latest = directory / LATEST
        if latest.exists():  # previous.pt <- a second name of latest.pt: latest.pt never goes away
            link = directory / f".prev-{os.getpid()}.tmp"
            if link.exists():
                link.unlink()
            try:
                os.link(latest, link)
            except OSError:  # a filesystem without hard links
                shutil.copy2(latest, link)
            os.replace(link, directory / PREVIOUS)
        fault_point("rotated")
        os.replace(tmp, latest)
        fsync(directory)
    except BaseException:
        for leftover in (tmp, directory / f".prev-{os.getpid()}.tmp"):
            if os.path.exists(leftover):
                os.unlink(leftover)
        raise
    return directory / LATEST


FAULT_HOOK = None  # tests: a callable(stage) that may raise, to simulate a crash at a stage


def fault_point(stage: str) -> None:
    if FAULT_HOOK is not None:
        FAULT_HOOK(stage)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and check a checkpoint; any problem raises CheckpointError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated, corrupt, or not a torch file
        prev = path.with_name(PREVIOUS)
        hint = f"; the previous checkpoint {str(prev)!r} may still be usable" if prev.exists() and prev != path else ""
        reason = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}" if str(exc) else type(exc).__name__
        if "Weights only load failed" in str(exc):  # torch's advice (weights_only=False) is not ours
            reason = "it holds objects other than tensors and plain containers, which byot_ray never loads"
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read ({reason}){hint}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {str(path)!r}: expected a dict, got {type(state).__name__}")
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} is missing {', '.join(missing)}")
    if state["format"] != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} has format version {state['format']!r}; "
                              f"this byot_ray reads format version {FORMAT}")
    return state


def _candidates(directory: str | Path) -> tuple[Path, Path]:
    """The checkpoints of a run folder, newest first."""
    return Path(directory) / LATEST, Path(directory) / PREVIOUS


def find_latest(directory: str | Path) -> Path | None:
    """``latest.pt``, else ``previous.pt`` (a crash can leave only the older one)."""
    return next((p for p in _candidates(directory) if p.exists()), None)


def load_latest(directory: str | Path) -> tuple[dict[str, Any], Path] | None:
    """The newest readable checkpoint of a run folder and its path: ``latest.pt``, or
    ``previous.pt`` when latest is unreadable (said on stderr); None when there is none.
    A run folder whose checkpoints are all unreadable raises ``CheckpointError``."""
    errors = []
    for path in (p for p in _candidates(directory) if p.exists()):
        try:
            return load_checkpoint(path), path
        except CheckpointError as exc:
            errors.append(exc)
            print(f"[byot_ray] {exc}", file=sys.stderr, flush=True)
    if errors:
        raise CheckpointError("; ".join(str(e) for e in errors))
    return None
