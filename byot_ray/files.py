"""Small files written whole or not at all: a crash (or a full disk) mid-write leaves the
previous file, never a torn one that a resume or a reader would then choke on."""

from __future__ import annotations

import os
import secrets
from pathlib import Path


def fsync(path: str | Path) -> None:
    """Flush ``path`` to disk: a file some other writer closed (e.g. Parquet's), before it is
    renamed; or a folder, to make a rename in it durable (the entry, not only the bytes)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temp_name(path: Path) -> Path:
    """A fresh hidden name beside ``path``, for writing it before the rename."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a temp file beside it (the umask's permissions,
    as a plain write), fsynced, renamed over ``path``, and the folder fsynced."""
    path = Path(path)
    tmp = temp_name(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync(path.parent)
    return path


def write_json(path: str | Path, data, indent: int | None = 1, sort_keys: bool = False) -> Path:
    """``data`` as JSON text (and a final newline) at ``path``, written atomically
    (:func:`write_atomic`), its folder made first: a results file or a cache that an interrupt
    never leaves half-written."""
    import json

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, json.dumps(data, indent=indent, sort_keys=sort_keys) + "\n")


def sqlite_artifact_location(tracking_uri: str) -> str | None:
    """Where an MLflow experiment of a SQLite store keeps its artifacts: beside the store,
    however it was named (MLflow's default is ./mlruns of whatever folder the first run
    started in, and a report loses them when that folder goes); None for other stores."""
    if not tracking_uri.startswith("sqlite:///"):
        return None
    return (Path(tracking_uri[len("sqlite:///"):]).resolve().parent / "artifacts").as_uri()
