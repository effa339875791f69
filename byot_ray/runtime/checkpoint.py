"""Atomic checkpoints that load with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors and Python scalars/containers (no pickled
objects): student weights and optimizer, iteration, step counters, RNG states, the
MLflow run id. It is written to a temporary file in the same directory, fsynced and
renamed over ``latest.pt``, so a crash mid-write leaves the previous one intact.
"""

from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch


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
        if latest.exists():
            os.replace(latest, directory / PREVIOUS)
        os.replace(tmp, latest)
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return directory / LATEST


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
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]}){hint}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {str(path)!r}: expected a dict, got {type(state).__name__}")
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} is missing {', '.join(missing)}")
    if state["format"] != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r}: format {state['format']} is not {FORMAT}")
    return state


def find_latest(directory: str | Path) -> Path | None:
    path = Path(directory) / LATEST
    return path if path.exists() else None
