"""Checkpoints of a run and the restore of its central actor after a crash.

A checkpoint is the central actor's ``get_state()`` plus the run's counters
(``checkpoint.RunState``), written atomically into the run folder. If the central actor
dies mid-phase, Ray restarts it empty: the last checkpoint is loaded into it and the
counters roll back to that checkpoint, so the loop repeats the iterations after it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import ray

from byot_ray.learning.checkpoint import RunState, load_latest, rng_state, save_checkpoint
from byot_ray.runtime.common import StudentLost

#: errors that mean the central actor lost its state (then: ``RunCheckpoints.restore_central``)
CENTRAL_LOST: tuple[type[BaseException], ...] = (ray.exceptions.RayActorError, StudentLost)
RESTART_WAIT_S = 180  # how long a restore waits for Ray to restart the central actor


class RunCheckpoints:
    def __init__(self, run_dir: Path, state: RunState, central, say: Callable[[str], None]):
        self.run_dir, self.state, self.central, self.say = run_dir, state, central, say

    def save(self, extra: dict | None = None) -> None:
        """The central actor's state (student + optimizer) plus counters, atomically."""
        try:
            central = ray.get(self.central.get_state.remote())
        except CENTRAL_LOST:
            # it died after its phase: its next call fails too, and the loop then restores
            # the previous checkpoint (restore_central), so nothing half-saved is written
            self.say("checkpoint skipped: the central actor died; it is restored at its next call")
            return
        save_checkpoint(self.run_dir, {**central, **(extra or {}), "iteration": self.state.iteration,
                                       "env_steps_per_game": self.state.env_steps_per_game,
                                       "rng": rng_state(), "mlflow_run_id": self.state.mlflow_run_id,
                                       "run_state": json.dumps(self.state.__dict__)})

    def restore_central(self, exc: Exception):
        """The central actor died mid-phase: Ray restarted it empty, so reload the last
        checkpoint into it and roll the counters back to that checkpoint. Returns the
        restored student's weights (an object reference)."""
        self.say(f"the central actor failed ({type(exc).__name__}); restoring the last checkpoint")
        found = load_latest(self.run_dir)
        if found is None:
            raise RuntimeError("the central actor failed before the first checkpoint") from exc
        ckpt, _ = found
        deadline = time.monotonic() + RESTART_WAIT_S
        while True:  # Ray is restarting it: calls fail as "unavailable" until it is back
            try:
                ray.get(self.central.set_state.remote(ckpt))
                break
            except ray.exceptions.ActorUnavailableError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        saved = json.loads(ckpt["run_state"])
        self.state.iteration, self.state.env_steps_per_game = saved["iteration"], saved["env_steps_per_game"]
        self.state.central_restores += 1
        self.say(f"restored the central actor at iteration {self.state.iteration} "
                 f"(restores so far: {self.state.central_restores}); iterations after it run again, and "
                 "MLflow keeps the values they logged first")
        return self.central.weights.remote()
