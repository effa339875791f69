"""Ray for one run: connect (or start) it, size and reserve the run's placement group,
build the algorithm's actors in it, wait for a phase's calls while watching the group, and
give everything back at the end."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import ray
from ray.util.placement_group import placement_group_table, remove_placement_group

from byot_ray.config import Config
from byot_ray.learning.checkpoint import RunState
from byot_ray.learning.models import native_bf16
from byot_ray.runtime.actors import Actors
from byot_ray.runtime.connect import alive_nodes, connect_ray
from byot_ray.runtime.planner import NodeLost, PhaseTimeout, leave_cpus, plan_resources, reserve_plan
from byot_ray.runtime.tracking import actor_config

RELEASE_WAIT_S = 10.0  # how long release() waits for Ray to free the placement group


class RunPlacement:
    """The run's Ray side. ``state`` and ``run_dir`` only name, in a stopped run's error,
    the iteration it stopped at and where its checkpoint is."""

    def __init__(self, cfg: Config, games: list[str], state: RunState, run_dir: Path, say: Callable[[str], None]):
        self.cfg, self.games, self.state, self.run_dir, self.say = cfg, games, state, run_dir, say
        self.started_ray = False
        self.plan = None
        self.pg = None  # the run's placement group and actors, once placed
        self.actors: Actors | None = None

    def reserve(self, cpus_outside_plan: float) -> None:
        """Connect to Ray, plan every actor's resources and reserve them as one placement group."""
        cfg = self.cfg
        self.started_ray = connect_ray(cfg)
        self.plan = plan_resources(leave_cpus(alive_nodes(), cpus_outside_plan), len(self.games), cfg.runtime)
        if cpus_outside_plan:
            self.plan.notes.append(f"{cpus_outside_plan:g} CPU left outside the run's reservation for Ray Data's "
                                   "read tasks")
        self.pg, self.plan = reserve_plan(self.plan, cfg.runtime.placement_timeout_s, self.say)
        self.say(f"{cfg.algo} on {len(self.games)} games ({', '.join(self.games)}); "
                 f"plan: {self.plan.describe()}")
        if cfg.model.precision == "bf16" and not self.plan.distiller.num_gpus and not native_bf16("cpu"):
            self.plan.notes.append("model.precision=bf16 on a CPU without native bfloat16 (AMX or "
                                   "AVX512-BF16 on this driver's node): emulated, slower than fp32")
        for note in self.plan.notes:
            self.say(f"note: {note}")

    def place(self, algorithm, shape, tag: str) -> Actors:
        """The algorithm's actors in the placement group, started and answering."""
        cfg = self.cfg
        self.actors = Actors(actor_config(cfg), self.games, shape, self.plan, self.pg, tag=tag, algorithm=algorithm)
        self.actors.wait_ready(cfg.runtime.placement_timeout_s + 120)
        return self.actors

    @staticmethod
    def get(ref):
        """A central actor's answer (``ray.get``)."""
        return ray.get(ref)

    def gather(self, refs: list) -> list:
        """``ray.get(refs)`` of a phase's per-game calls, watching the placement group. A
        killed worker is restarted by Ray in its bundle and its task retried; a lost node's
        bundles are placed again by Ray on a node with room, and their actors restart
        there. While no node has room, say so and wait at most ``runtime.node_wait_s``, then
        stop (``NodeLost``): the last checkpoint stays, and the same command resumes. Calls
        not all answered within ``runtime.phase_timeout_s`` while the group is whole (a hung
        call) stop the run too (``PhaseTimeout``), naming the games whose actors it waited for."""
        wait_s, deadline = self.cfg.runtime.node_wait_s, None
        phase_s = self.cfg.runtime.phase_timeout_s
        give_up = time.monotonic() + phase_s
        while True:
            _, pending = ray.wait(refs, num_returns=len(refs), timeout=min(5.0, wait_s, phase_s))
            if not pending:
                return ray.get(refs)
            state = placement_group_table(self.pg).get("state")
            if state == "CREATED" and time.monotonic() > give_up:
                names = [self.games[i] if len(refs) == len(self.games) else f"call {i}"
                         for i, ref in enumerate(refs) if ref in pending]
                raise PhaseTimeout(
                    f"the per-game actors of {', '.join(names)} did not answer within runtime.phase_timeout_s="
                    f"{phase_s:g} s while the placement group was whole (a hung call, e.g. a read that never "
                    f"ends). The run stopped at iteration {self.state.iteration}; its last checkpoint is in "
                    f"{self.run_dir}: run the same command again to resume it")
            if state == "CREATED":
                if deadline is not None:
                    self.say("the placement group is whole again: the lost actors were placed on other nodes")
                deadline = None
                continue
            now = time.monotonic()
            if deadline is None:
                deadline = now + wait_s
                self.say(f"a node holding part of the run's placement group is gone (state {state}); "
                         f"waiting up to {wait_s:g} s (runtime.node_wait_s) for a node with room "
                         f"for its actors ({self.plan.describe()})")
            elif now > deadline:
                raise NodeLost(
                    f"no node took the lost actors within runtime.node_wait_s={wait_s:g} s (placement group "
                    f"{state}). The run stopped at iteration {self.state.iteration}; its last checkpoint is in "
                    f"{self.run_dir}: add nodes and run the same command again to resume it")

    def release(self) -> None:
        """Give back what the run holds on a Ray it joined (a notebook's, a test's, a
        cluster's), so that the next run there can place its own: its actors and its
        placement group (named ``byot_ray``: a second one by that name is refused)."""
        if self.actors is not None:
            self.actors.kill()
            self.actors = None
        if self.pg is not None:
            remove_placement_group(self.pg)
            # Ray removes it asynchronously: wait (briefly) until its CPUs are free again, or
            # a job started right after this one finds none available
            deadline = time.monotonic() + RELEASE_WAIT_S
            while placement_group_table(self.pg).get("state") != "REMOVED" and time.monotonic() < deadline:
                time.sleep(0.05)
            self.pg = None

    def close(self) -> None:
        """The end of the run: a Ray it started is shut down (its actors and placement group go
        with it); on a Ray it joined, its actors and placement group are given back."""
        if self.started_ray:
            ray.shutdown()
            self.started_ray = False
        elif self.actors is not None or self.pg is not None:
            try:
                self.release()
            except Exception as e:  # noqa: BLE001 - never hide why the run ended
                self.say(f"could not give back the run's actors and placement group: {e!r}")
