"""One run per folder: a run holds an exclusive lock on its base folder
(``<output_dir>/<run name>/.lock``) from before it reads ``CURRENT`` until it ends.

A second identical command would otherwise resume the run that is still going, both
writing the same ``latest.pt`` and MLflow run. It fails at once naming the holder (PID,
host, start, command) or, with ``--wait``, waits until the holder ends. The lock is an
``flock`` on an open file, so the kernel releases it when its process dies however it
died: a lock file still naming a holder when the lock is free was left by a run that was
killed, and is taken over with a message.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

LOCK_FILE = ".lock"


class RunLocked(RuntimeError):
    """The run folder is held by another running process; the message names it."""


def _holder(fd: int) -> dict | None:
    """Who the lock file says holds it (None: nobody, or unreadable)."""
    raw = os.pread(fd, 1 << 16, 0)
    try:
        who = json.loads(raw) if raw.strip() else None
    except ValueError:
        return None
    return who if isinstance(who, dict) else None


def describe(who: dict | None) -> str:
    if not who:
        return "a process that did not say who it is"
    return (f"PID {who.get('pid')} on host {who.get('host')}, started {who.get('started')}: "
            f"{who.get('command')}")


class RunLock:
    """The held lock of one run folder; ``release()`` (or the process's end) frees it."""

    def __init__(self, root: Path, wait: bool = False, say=print, poll_s: float = 1.0):
        self.path = Path(root) / LOCK_FILE
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            self._acquire(wait, say, poll_s)
        except BaseException:
            os.close(self.fd)
            raise
        left = _holder(self.fd)
        if left:
            say(f"taking over the lock of {self.path.parent}: its last holder ({describe(left)}) ended "
                "without releasing it (it was killed)")
        me = {"pid": os.getpid(), "host": socket.gethostname(),
              "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "command": " ".join([os.path.basename(sys.executable), *sys.argv])}
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, json.dumps(me).encode(), 0)
        os.fsync(self.fd)

    def _acquire(self, wait: bool, say, poll_s: float) -> None:
        waiting = False
        while True:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except BlockingIOError:
                who = describe(_holder(self.fd))
                if not wait:
                    raise RunLocked(
                        f"run folder {self.path.parent} is in use by a run still going ({who}); wait for it with "
                        "--wait, or start this one under another name (mlflow.run_name=...)") from None
                if not waiting:
                    say(f"waiting for the run folder {self.path.parent}, in use by {who} (--wait)")
                    waiting = True
                time.sleep(poll_s)
            except OSError as exc:  # e.g. a filesystem without locks: running unguarded is not an option
                raise RunLocked(f"run folder {self.path.parent} cannot be locked ({exc.strerror or exc}); choose an "
                                "output_dir on a filesystem with file locks") from None

    def release(self) -> None:
        """Say nobody holds it (an empty file), then unlock."""
        if self.fd < 0:
            return
        try:
            os.ftruncate(self.fd, 0)
        finally:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = -1
