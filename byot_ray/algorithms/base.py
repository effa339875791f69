"""The interface between the one training loop and an algorithm.

The loop (``loop.py``) owns the budget, progress, evaluation, checkpoints and resume; an
algorithm only says which actors it needs and what one iteration does with them.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import ClassVar

from byot_ray.config import Config, ConfigError


@dataclass
class IterationResult:
    """What one iteration hands back to the loop."""

    metrics: dict[str, float] = field(default_factory=dict)  # logged at the iteration's step
    game_metrics: list[dict] = field(default_factory=list)  # per game, in game order ("train_return")
    summary: str = ""  # a few words for the progress bar


def get_outputs(metrics_ref, *other_refs):
    """``ray.get(metrics_ref)`` of a call with several returns; if it failed, the other
    returns are fetched too (and their error dropped) so that Ray does not report them later
    as unhandled errors on stderr. The loop handles the raised error."""
    import ray

    try:
        return ray.get(metrics_ref)
    except BaseException:
        for ref in other_refs:
            try:
                ray.get(ref)
            except BaseException:  # noqa: S110 - the same failure, already being raised
                pass
        raise


class Algorithm(abc.ABC):
    """One training algorithm on the shared loop.

    Class attributes declare the actors (built by ``runtime.actors.Actors`` inside the
    run's placement group): ``game_actor``, one per game, and ``central_actor``, which
    holds the run's state (checkpointed, restored after a crash, weights evaluated).
    ``central_kwargs`` go to the central actor's constructor.
    """

    name: ClassVar[str]
    game_actor: ClassVar[type]
    central_actor: ClassVar[type]
    central_kwargs: ClassVar[dict] = {}
    spawns_teachers: ClassVar[bool] = False  # teachers copied from the student (keep_optimizer_state applies)
    trains_per_game: ClassVar[bool] = True  # its final batch comes from N_F updates (buffer_rollouts <= N_F)
    combines_game_gradients: ClassVar[bool] = False  # one learner steps on every game's gradient
    distills: ClassVar[bool] = False  # runs the distiller (distill.* applies)

    def __init__(self, run):
        """``run`` is the ``RunSession``: config, games, actors, state, logging."""
        self.run, self.cfg = run, run.cfg
        self.games = run.games
        self.per_game = run.actors.per_game
        self.central = run.actors.central
        self.inputs = run.inputs  # what ``load_inputs`` returned

    # ------------------------------------------------------------------ declared by the class

    @classmethod
    def steps_per_iteration(cls, cfg: Config) -> int:
        """Env steps each game takes in one iteration: N_F PPO updates of T x N steps."""
        return cfg.finetune.updates * cfg.ppo.horizon * cfg.envs.num_envs

    @classmethod
    def game_actor_for(cls, cfg: Config) -> type:
        """The per-game actor class for this config (``game_actor`` unless an algorithm has
        several, e.g. offline_pd: a dataset reader or a live expert)."""
        return cls.game_actor

    @classmethod
    def cpus_outside_plan(cls, cfg: Config) -> float:
        """CPUs the plan leaves unreserved for tasks the run starts outside its placement
        group (Ray Data's tasks, which a placement group's bundles cannot host): with
        ``distill.loader=ray_data`` the distiller's ``from_arrow_refs`` starts 1-CPU tasks
        and would wait forever on a cluster the plan had reserved whole."""
        return 1.0 if cfg.distill.loader == "ray_data" else 0.0

    @classmethod
    def check_config(cls, cfg: Config) -> None:
        """Refuse values this algorithm cannot honour (raise ``ConfigError`` naming the key)."""
        if cls.trains_per_game and cfg.finetune.buffer_rollouts > cfg.finetune.updates:
            raise ConfigError(
                f"finetune.buffer_rollouts: expected at most finetune.updates "
                f"({cfg.finetune.updates}), got {cfg.finetune.buffer_rollouts}")
        if cfg.finetune.keep_optimizer_state and not cls.spawns_teachers:
            raise ConfigError(f"finetune.keep_optimizer_state: algo={cfg.algo} spawns no teachers, "
                              "so there is no teacher optimizer to keep; leave it false")
        if cfg.finetune.multigame_clip != "per_game" and not cls.combines_game_gradients:
            raise ConfigError(f"finetune.multigame_clip: algo={cfg.algo} does not combine games' "
                              "gradients in one learner (only multitask_ppo and pcgrad do); leave it per_game")
        if cfg.distill.stop_kl is not None and not cls.distills:
            raise ConfigError(f"distill.stop_kl: algo={cfg.algo} does not distill; leave it null")

    @classmethod
    def load_inputs(cls, cfg: Config, games: list[str]):
        """Read and check the files the algorithm needs, before Ray starts and before an
        MLflow run exists; the result is ``self.inputs``."""
        return None

    # ------------------------------------------------------------------ driven by the loop

    def start(self, resumed: bool) -> None:
        """Once, after the central actor was begun (new run) or restored (``resumed``)."""

    @abc.abstractmethod
    def iteration(self) -> IterationResult:
        """One iteration. Errors in ``run.central_lost`` make the loop restore the last
        checkpoint, call ``restored()`` and repeat the iteration."""

    def restored(self) -> None:
        """After the loop reloaded the last checkpoint into the central actor."""

    def eval_targets(self) -> list[tuple[object, list[str] | None]]:
        """What the evaluator plays now: ``(weights, games)`` pairs, ``games=None`` for
        every game. Default: the central actor's network on every game."""
        return [(self.central.weights.remote(), None)]

    def eval_metrics(self, result: dict[str, dict]) -> dict[str, float]:
        """Extra metrics logged with an evaluation (``result``: the evaluator's per game)."""
        return {}

    def finish(self) -> None:
        """After the final evaluation and checkpoint (e.g. export the experts)."""
