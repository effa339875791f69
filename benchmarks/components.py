"""Component benchmarks on this machine; results merge into benchmarks/results/components.json.

    python benchmarks/components.py [--seconds 2]

Environment throughput, random actions, one process: MinAtar (every game, N=1 and
N=64) and EnvPool Atari (Breakout and Pong, N=8/32, 1/2 EnvPool threads). One "step" is
one env step (an Atari step is ``frame_skip`` emulator frames). Other sections (e.g.
"ppo") written by other benchmarks are kept: each run replaces only its own keys.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from byot_ray.config import AtariSettings, MinAtarSettings
from byot_ray.envs import make_vec_env
from byot_ray.envs.suites import MINATAR_GAMES

RESULTS = Path(__file__).resolve().parent / "results" / "components.json"


def _steps_per_s(env, seconds: float, seed: int = 0) -> tuple[float, int]:
    """Random-action env steps per second (all envs counted) over ~``seconds``."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.spec.num_actions, (256, env.num_envs))
    env.reset()
    for k in range(5):  # warm-up: first steps of EnvPool threads / caches
        env.step(actions[k])
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for k in range(8):
            env.step(actions[(calls + k) % 256])
        calls += 8
    return calls * env.num_envs / elapsed, calls


def bench_envs(seconds_per_case: float = 2.0) -> dict:
    """``{case: {"suite", "game", "num_envs", "num_threads", "steps_per_s", "calls"}}``."""
    cases = [("minatar", g, n, 1) for g in MINATAR_GAMES for n in (1, 64)]
    cases += [("atari", g, n, t) for g in ("Breakout", "Pong") for n in (8, 32) for t in (1, 2)]
    out = {}
    for suite, game, n, threads in cases:
        settings = AtariSettings() if suite == "atari" else MinAtarSettings()
        env = make_vec_env(game, n, settings, seed=0, num_threads=threads)
        sps, calls = _steps_per_s(env, seconds_per_case)
        env.close()
        name = f"{suite}/{game}/N{n}" + (f"/threads{threads}" if suite == "atari" else "")
        out[name] = {"suite": suite, "game": game, "num_envs": n, "num_threads": threads,
                     "steps_per_s": round(sps, 1), "calls": calls}
        print(f"{name:32s} {sps:12,.0f} steps/s", flush=True)
    return out


def machine_info() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass

    def version(pkg: str) -> str | None:
        try:
            return importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            return None

    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "torch": version("torch"), "envpool": version("envpool"),
            "minatar": version("minatar"), "numpy": version("numpy")}


def write_results(section: str, results: dict, path: Path = RESULTS) -> None:
    """Merge ``{section: results}`` (plus command/machine/date) into the JSON file."""
    data = json.loads(path.read_text()) if path.exists() else {}
    data[section] = results
    data["command"] = " ".join([Path(sys.executable).name] + sys.argv)
    data["machine"] = machine_info()
    data["date"] = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timed seconds per case")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    write_results("envs", bench_envs(args.seconds), args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
