"""Which machine a measurement came from (results are compared only within one machine: its
CPU model changes between sessions): one line for a table, or a record with the versions of
the packages the numbers depend on. Standard library only, so any script can say it."""

from __future__ import annotations

import os
import platform
from importlib import metadata


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine() or "unknown CPU"


def machine_summary() -> str:
    """'<CPU model>, <N> cores', e.g. 'AMD EPYC, 2 cores'."""
    return f"{cpu_model()}, {os.cpu_count()} cores"


def package_version(name: str) -> str | None:
    """The installed version of a distribution, None where it is not installed."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def machine_info(packages: tuple[str, ...] = ("torch", "numpy")) -> dict:
    """``{"cpu", "cores", "python", <package>: version or None, ...}``: what a timing or a
    bit-identical float depends on besides the code."""
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            **{p: package_version(p) for p in packages}}
