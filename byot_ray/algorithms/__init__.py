"""The registry of training algorithms: ``algo`` name -> the class that implements it.

Adding an algorithm is one file here (a subclass of ``base.Algorithm``) plus one entry
below; the loop (``loop.py``), the config check and the command line find it by name.
Entries are import paths, imported when a config naming them is checked: an algorithm's
module imports no Ray (its actors' modules place Ray's own imports where the actor runs,
and it reaches Ray only through its ``base.RunContext``), so reading a config does not
start or import Ray.
"""

from __future__ import annotations

import importlib

ALGORITHMS: dict[str, str] = {
    "byot": "byot_ray.algorithms.byot:BYOT",
    "offline_pd": "byot_ray.algorithms.offline_pd:OfflinePD",
    "centroid": "byot_ray.algorithms.centroid:Centroid",
    "multitask_ppo": "byot_ray.algorithms.multitask_ppo:MultiTaskPPO",
    "pcgrad": "byot_ray.algorithms.pcgrad:PCGrad",
    "ppo_experts": "byot_ray.algorithms.ppo_experts:PPOExperts",
}

#: Names a config may still carry from an older byot_ray, with what to run instead.
REMOVED: dict[str, str] = {
    "offline": "'offline' was removed: algo=offline_pd distils from the same experts, played live "
               "(expert_checkpoints: game -> checkpoint, byot_ray's or any teacher's), or from a dataset "
               "(offline_pd.dataset); set algo=offline_pd",
}


def get(name: str):
    """The algorithm class registered as ``name``."""
    if name in REMOVED:
        raise KeyError(f"algo: {REMOVED[name]}")
    if name not in ALGORITHMS:
        raise KeyError(f"unknown algo {name!r}; expected one of {', '.join(map(repr, ALGORITHMS))}")
    module, cls = ALGORITHMS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def check_config(cfg) -> None:
    """Refuse what ``cfg.algo`` cannot honour (its class's ``check_config``)."""
    get(cfg.algo).check_config(cfg)


def steps_per_iteration(cfg) -> int:
    """Env steps each game takes in one iteration of ``cfg.algo`` (the one place it is computed)."""
    return get(cfg.algo).steps_per_iteration(cfg)


__all__ = ["ALGORITHMS", "REMOVED", "get", "check_config", "steps_per_iteration"]
