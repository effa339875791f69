"""The interface between the one training loop and an algorithm.

The loop (``loop.py``) owns the budget, progress, evaluation, checkpoints and resume; an
algorithm only says which actors it needs and what one iteration does with them, and sees
its run through a ``RunContext`` (the actors, the counters, how to wait for a phase, where
to log), never the whole ``runtime.session.RunSession``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar

from byot_ray.config import Config, ConfigError
from byot_ray.learning.checkpoint import RunState


@dataclass
class IterationResult:
    """What one iteration hands back to the loop."""

    metrics: dict[str, float] = field(default_factory=dict)  # logged at the iteration's step
    game_metrics: list[dict] = field(default_factory=list)  # per game, in game order ("train_return")
    summary: str = ""  # a few words for the progress bar


@dataclass(frozen=True)
class RunContext:
    """What an algorithm sees of its run (built by ``runtime.session.RunSession.context``).

    ``state`` is the run's live counters (``iteration``, ``env_steps_per_game``): read
    them, the loop advances them. ``gather`` waits for a phase's per-game calls while
    watching the placement group (a lost node, a hung call); ``get`` fetches a central
    actor's answer. ``last_eval()`` is the last logged evaluation (``{"step", "games"}``)."""

    cfg: Config
    games: list[str]
    norm: str  # "hns" (Atari) or "ens" (MinAtar): the normalised score's name
    run_dir: Path
    inputs: Any  # what the algorithm's ``load_inputs`` returned
    per_game: list  # one actor handle per game, in game order
    central: Any  # the central actor's handle
    state: RunState
    gather: Callable[[list], list]
    get: Callable[[Any], Any]
    say: Callable[[str], None]
    log_metrics: Callable[[dict[str, float], int], None]
    last_eval: Callable[[], dict | None]

    def get_outputs(self, metrics_ref, *other_refs):
        """``get(metrics_ref)`` of a call with several returns; if it failed, the other
        returns are fetched too (and their error dropped) so that Ray does not report them
        later as unhandled errors on stderr. The loop handles the raised error."""
        try:
            return self.get(metrics_ref)
        except BaseException:
            for ref in other_refs:
                try:
                    self.get(ref)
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

    def __init__(self, run: RunContext):
        """``run``: what the algorithm sees of its run (config, games, actors, counters, logging)."""
        self.run, self.cfg = run, run.cfg
        self.games = run.games
        self.per_game = run.per_game
        self.central = run.central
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
        """One iteration. An error that means the central actor lost its state
        (``runtime.run_checkpoints.CENTRAL_LOST``) makes the loop restore the last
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
