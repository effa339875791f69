"""Places a run's actors in its placement group and connects nothing else.

One per-game actor per game (bundle g; its class is the algorithm's ``game_actor``: a
``Teacher``, a ``RolloutCollector`` or an ``ExpertLearner``), the algorithm's central
actor (the ``Distiller``, the ``MultiGameLearner`` or the ``ExpertsKeeper``) and the
``Evaluator``. Per-game actors and the evaluator are restarted by Ray on a crash (at most
``MAX_RESTARTS`` times) and their task retried until the restart answers: a lost node's
actor is "temporarily unavailable" until Ray notices the node's death (tens of seconds)
and places it elsewhere, so a fixed number of retries would be spent in a second. The
central actor holds the run's state, so the loop restores it.
"""

from __future__ import annotations

import ray
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from byot_ray.config import Config, to_dict
from byot_ray.runtime.evaluator import Evaluator
from byot_ray.seeding import train_seed

MAX_RESTARTS = 3  # per actor; a task waits for the restart (max_task_retries=-1)


class Actors:
    def __init__(self, cfg: Config, games: list[str], shape, plan, pg, tag: str, algorithm):
        self.ray, self.cfg, self.games, self.shape, self.plan = ray, cfg, games, shape, plan
        strategy = lambda i: PlacementGroupSchedulingStrategy(pg, placement_group_bundle_index=i)  # noqa: E731
        cfg_dict = to_dict(cfg)  # small: passed by value, so a restarted actor can rebuild
        game_cls = algorithm.game_actor_for(cfg)
        self.per_game = [
            ray.remote(game_cls).options(
                name=f"{game_cls.role}:{g}", namespace=tag, num_cpus=t.num_cpus, num_gpus=t.num_gpus,
                max_restarts=MAX_RESTARTS, max_task_retries=-1, scheduling_strategy=strategy(i),
            ).remote(g, i, cfg_dict, shape, train_seed(cfg.seed, i), t.torch_threads,
                     "cuda" if t.num_gpus else "cpu")
            for i, (g, t) in enumerate(zip(games, plan.teachers))]
        d, central_cls = plan.distiller, algorithm.central_actor
        self.central = ray.remote(central_cls).options(
            name=central_cls.role, namespace=tag, num_cpus=d.num_cpus,
            num_gpus=d.num_gpus, max_restarts=MAX_RESTARTS, max_task_retries=0,
            scheduling_strategy=strategy(plan.num_teachers),
        ).remote(cfg_dict, shape, cfg.seed, d.torch_threads, "cuda" if d.num_gpus else "cpu",
                 **algorithm.central_kwargs)
        e = plan.evaluator
        self.evaluator = ray.remote(Evaluator).options(
            name=Evaluator.role, namespace=tag, num_cpus=e.num_cpus, max_restarts=MAX_RESTARTS,
            max_task_retries=-1,
            scheduling_strategy=strategy(plan.num_teachers + 1),
        ).remote(games, cfg_dict, shape, cfg.seed, e.torch_threads)

    def kill(self) -> None:
        """End every actor of the run, for good (no restart)."""
        for actor in [*self.per_game, self.central, self.evaluator]:
            self.ray.kill(actor, no_restart=True)

    def wait_ready(self, timeout_s: float) -> None:
        """Actor constructors build envs and models; surface their errors at once."""
        refs = [a.ping.remote() for a in self.per_game] + [self.central.weights.remote()]
        ready, pending = self.ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
        self.ray.get(ready)
        if pending:
            raise RuntimeError(f"{len(pending)} actors did not start within {timeout_s:g} s")
