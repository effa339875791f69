"""The registry of training algorithms: ``algo`` name -> the class that implements it.

Adding an algorithm is one file here (a subclass of ``base.Algorithm``) plus one entry
below; the loop (``loop.py``), the config check and the command line find it by name.
Entries are import paths so that reading a config does not import Ray.
"""

from __future__ import annotations

import importlib

ALGORITHMS: dict[str, str] = {
    "byot": "byot_ray.algorithms.byot:BYOT",
    "offline": "byot_ray.algorithms.offline:OfflineBYOT",
    "offline_pd": "byot_ray.algorithms.offline_pd:OfflinePD",
    "centroid": "byot_ray.algorithms.centroid:Centroid",
    "multitask_ppo": "byot_ray.algorithms.multitask_ppo:MultiTaskPPO",
    "pcgrad": "byot_ray.algorithms.pcgrad:PCGrad",
    "ppo_experts": "byot_ray.algorithms.ppo_experts:PPOExperts",
}


def get(name: str):
    """The algorithm class registered as ``name``."""
    if name not in ALGORITHMS:
        raise KeyError(f"unknown algo {name!r}; expected one of {', '.join(map(repr, ALGORITHMS))}")
    module, cls = ALGORITHMS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def steps_per_iteration(cfg) -> int:
    """Env steps each game takes in one iteration of ``cfg.algo`` (the one place it is computed)."""
    return get(cfg.algo).steps_per_iteration(cfg)


__all__ = ["ALGORITHMS", "get", "steps_per_iteration"]
