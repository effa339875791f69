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


VECTOR_ISAS = ("avx512f", "avx2", "avx", "sse4_2")  # widest first: what a math library's kernels pick


def cpu_id() -> str:
    """x86 family and model and the widest vector instruction set (``/proc/cpuinfo``), e.g.
    'family 25 model 1, avx2': two machines of one model name (an 'AMD EPYC' of another
    generation) can pick other kernels in torch's math libraries, and so other float results."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("cpu family", "model", "flags") and key not in fields:
                    fields[key] = value.strip()
                if not line.strip() and fields:
                    break
    except OSError:
        return "unknown"
    flags = set(fields.get("flags", "").split())
    isa = next((i for i in VECTOR_ISAS if i in flags), "no " + VECTOR_ISAS[-1])
    if "cpu family" not in fields:
        return isa
    return f"family {fields['cpu family']} model {fields.get('model', '?')}, {isa}"


def machine_summary() -> str:
    """'<CPU model>, <N> cores (<cpu_id>)', e.g. 'AMD EPYC, 2 cores (family 25 model 1, avx2)'."""
    return f"{cpu_model()}, {os.cpu_count()} cores ({cpu_id()})"


def package_version(name: str) -> str | None:
    """The installed version of a distribution, None where it is not installed."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def machine_info(packages: tuple[str, ...] = ("torch", "numpy")) -> dict:
    """``{"cpu", "cpu_id", "cores", "python", <package>: version or None, ...}``: what a timing or a
    bit-identical float depends on besides the code."""
    return {"cpu": cpu_model(), "cpu_id": cpu_id(), "cores": os.cpu_count(), "python": platform.python_version(),
            **{p: package_version(p) for p in packages}}
