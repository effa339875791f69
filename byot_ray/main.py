"""``python -m byot_ray.main [--config FILE] [--overlay FILE ...] [key=value ...]``: the command line.

It reads and checks the config (the file, each overlay laid over it in order, e.g. a method
variant of ``configs/methods/``, then the overrides), then runs ``cfg.algo`` on the one training loop
(``byot_ray.algorithms.loop.train``). The BYOT iteration itself, as the paper's
Algorithm 1, reads top to bottom in ``byot_ray/algorithms/byot.py``; every other
algorithm is one file beside it.

Without ``RAY_ADDRESS`` a local Ray is started; with it (or under ``ray job submit``) the
same command runs on that cluster. A crashed worker is restarted by Ray and its task
retried; a crashed central actor or driver continues from the last checkpoint.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from byot_ray.config import ConfigError, load_config
from byot_ray.redaction import redact  # errors may quote an address with its credentials

DEFAULT_CONFIG = "configs/default.yaml"


# --------------------------------------------------------------------------- command line


def find_config(path: str | None) -> str:
    """``--config`` as given; the default also resolves against the repository root."""
    if path is not None:
        return path
    here = Path(DEFAULT_CONFIG)
    if here.exists():
        return str(here)
    return str(Path(__file__).resolve().parent.parent / DEFAULT_CONFIG)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m byot_ray.main",
        description="Bootstrap Your Own Teacher on Ray. Without arguments: configs/default.yaml "
                    "(BYOT on MinAtar-5, local Ray, local MLflow store).")
    p.add_argument("--config", help=f"YAML config (default: {DEFAULT_CONFIG})")
    p.add_argument("--overlay", action="append", default=[], metavar="FILE",
                   help="a YAML overlay laid over the config, before the overrides (repeatable, in order), "
                        "e.g. a method variant: --overlay configs/methods/byot_nd300.yaml")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--wait", action="store_true",
                   help="if the same run is going in another process, wait for it to end instead of failing")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="dotted overrides of any config key, e.g. ppo.clip=0.2 games=[breakout]")
    return p.parse_args(argv)


def run_config_name(path: str, overlays: list[str]) -> str:
    """The config's name in the run's name: ``minatar5+byot_nd300.yaml`` for an overlay on
    ``minatar5.yaml``, so a variant never resumes (or overwrites) the run of its base."""
    base = Path(path)
    return str(base.with_name("+".join([base.stem, *(Path(o).stem for o in overlays)]) + base.suffix))


def cli(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    path = find_config(args.config)
    try:
        cfg = load_config(path, args.overrides, overlays=args.overlay)
    except ConfigError as exc:
        print(f"byot_ray: config error: {redact(str(exc))}", file=sys.stderr)
        return 2
    # deferred: a config error is said before the training stack (Ray 1.1 s, measured) is imported
    from byot_ray.algorithms.loop import train
    from byot_ray.envs import UnknownGameError
    from byot_ray.learning.checkpoint import CheckpointError
    from byot_ray.runtime.connect import UnreachableError
    from byot_ray.runtime.planner import NodeLost, PhaseTimeout, PlacementError
    from byot_ray.runtime.runlock import RunLocked

    try:
        train(cfg, run_config_name(path, args.overlay), progress=not args.no_progress, wait=args.wait)
    except (NodeLost, PhaseTimeout) as exc:  # the run is checkpointed: the same command resumes it
        print(f"byot_ray: {type(exc).__name__}: {redact(str(exc))}", file=sys.stderr)
        return 3
    except (ConfigError, PlacementError, CheckpointError, UnknownGameError, UnreachableError, RunLocked) as exc:
        print(f"byot_ray: {type(exc).__name__}: {redact(str(exc))}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli())
