"""The one training loop every algorithm runs on.

Until the env-step budget is spent: one iteration of the algorithm, its metrics logged
at step = env steps per game; an evaluation of the new weights started on the
``Evaluator`` and, with ``eval.overlap``, collected while the next iteration runs (one
the loop waits for, the last, is played by the idle per-game actors: ``eval.spread``); a
checkpoint every ``checkpoint.every_iterations``. A crash of the central actor rolls back
to the last checkpoint and repeats the iteration; a crash of the driver is resumed by
running the same command again (``RunSession``). The last iteration's evaluation is
waited for, and the run ends with the per-game results table.
"""

from __future__ import annotations

import math
import sys
import time

import ray
from tqdm import tqdm

from byot_ray import algorithms
from byot_ray.config import Config
from byot_ray.runtime.run_checkpoints import CENTRAL_LOST
from byot_ray.runtime.session import RunSession

MAX_RESTORES_IN_A_ROW = 3  # a central actor that keeps dying is a failure, not a fault


def train(cfg: Config, config_path: str | None = None, progress: bool = True, wait: bool = False) -> dict:
    """Run ``cfg.algo`` to the budget (resuming an unfinished run of the same name);
    returns the final results (per-game rows, aggregates, run folder, MLflow run id).
    ``wait``: if another process is running the same run, wait for it instead of failing."""
    algorithm_cls = algorithms.get(cfg.algo)
    with RunSession(cfg, config_path, algorithm_cls, wait=wait) as run:
        algo = algorithm_cls(run.context())
        algo.start(resumed=run.ckpt is not None)
        state, per_iter = run.state, algorithm_cls.steps_per_iteration(cfg)
        tracking, checkpoints = run.tracking, run.checkpoints
        evaluation = OverlappedEvaluation(run, algo)
        evaluation.resume()
        bar = tqdm(total=cfg.env_steps_per_game, initial=min(state.env_steps_per_game, cfg.env_steps_per_game),
                   unit=" steps/game", disable=not progress, dynamic_ncols=True, file=sys.stdout)
        restores = 0
        while not state.done(cfg):
            t_iter = time.perf_counter()
            try:
                result = algo.iteration()
            except CENTRAL_LOST as exc:
                restores += 1
                if restores > MAX_RESTORES_IN_A_ROW:
                    raise RuntimeError(f"the central actor failed {restores} times in a row") from exc
                checkpoints.restore_central(exc)
                algo.restored()
                continue
            restores = 0
            state.iteration += 1
            state.env_steps_per_game += per_iter
            step = state.env_steps_per_game
            iter_s = time.perf_counter() - t_iter
            logged = tracking.record_train_returns(result.game_metrics)
            logged.update(tracking.record_faults(result.game_metrics))
            logged.update(result.metrics)
            logged.update({"perf/env_steps_per_s": per_iter * len(run.games) / iter_s,
                           "perf/iteration_s": iter_s})
            tracking.log(logged, step)  # to MLflow and to the Ray dashboard's metrics
            evaluation.collect(wait=False)

            last = state.done(cfg)
            if last or state.iteration % cfg.eval.every_iterations == 0:
                waited = last or not cfg.eval.overlap  # nothing else runs until it is done
                evaluation.start(step, spread=waited)
                if waited:
                    evaluation.collect(wait=True)
            if last or state.iteration % cfg.checkpoint.every_iterations == 0:
                evaluation.before_checkpoint()
                checkpoints.save()
            bar.update(min(per_iter, cfg.env_steps_per_game - bar.n))
            bar.set_postfix_str(
                f"it {state.iteration} | {iter_s:.1f}s" + (f" ({result.summary})" if result.summary else "")
                + f" | train return {_mean(state.train_returns):.2f}"
                + (f" | eval {run.norm} IQM {100 * tracking.eval_iqm():.1f}%" if state.eval_scores else ""))
        bar.close()
        evaluation.collect(wait=True)
        if state.eval_step != state.env_steps_per_game:  # resumed after the last iteration
            evaluation.start(state.env_steps_per_game, spread=True)
            evaluation.collect(wait=True)
            checkpoints.save()
        algo.finish()
        return run.finish()


class OverlappedEvaluation:
    """At most one evaluation in flight: started after an iteration, logged at that
    iteration's step when it is done (while the next iteration runs, with eval.overlap)."""

    def __init__(self, run, algo):
        self.run, self.algo = run, algo
        self.pending: tuple[list, int] | None = None  # (result refs, step)

    def resume(self) -> None:
        """A checkpoint taken while its own evaluation was in flight: evaluate it again now
        (the weights are the checkpoint's), so no evaluation step is lost to a crash."""
        state = self.run.state
        if state.pending_eval_step is not None and state.pending_eval_step == state.env_steps_per_game:
            self.run.say(f"re-running the evaluation at {state.pending_eval_step:,} steps/game, "
                         "in flight when the run stopped")
            self.start(state.pending_eval_step)
        state.pending_eval_step = None

    def before_checkpoint(self) -> None:
        """Only an evaluation of the weights being checkpointed may stay in flight (the
        checkpoint records it, see ``resume``); an older one is waited for and logged."""
        state = self.run.state
        if self.pending is not None and self.pending[1] != state.env_steps_per_game:
            self.collect(wait=True)
        state.pending_eval_step = None if self.pending is None else self.pending[1]

    def start(self, step: int, spread: bool = False) -> None:
        """``spread``: the loop will wait for this one, so with ``eval.spread`` each game is
        played by its own (idle) per-game actor, all at once, with the evaluator's threads
        (``runtime.evaluator.GameEvaluation``: the same scores as the evaluator's)."""
        self.collect(wait=True)
        spread = spread and self.run.cfg.eval.spread
        self.pending = (evaluation_calls(self.run.actors, self.algo.eval_targets(), self.run.games, spread), step)

    def collect(self, wait: bool) -> None:
        if self.pending is None:
            return
        refs, step = self.pending
        if not wait and len(ray.wait(refs, num_returns=len(refs), timeout=0)[0]) < len(refs):
            return
        t = time.perf_counter()
        result = {g: r for part in ray.get(refs) for g, r in part.items()}
        self.run.tracking.log_eval(result, step)
        if wait:  # the loop stood still for it: what eval.spread shortens
            self.run.tracking.log_metrics({"perf/eval_wait_s": time.perf_counter() - t}, step)
        extra = self.algo.eval_metrics(result)
        if extra:
            self.run.tracking.log_metrics(extra, step)
        self.pending = None
        self.run.state.pending_eval_step = None


def evaluation_calls(actors, targets: list[tuple[object, list[str] | None]], games: list[str],
                     spread: bool, episodes: int | None = None) -> list:
    """One evaluation's result refs: each ``(weights, games)`` target on the ``Evaluator``,
    or, ``spread``, each of its games on that game's per-game actor (all at once);
    ``episodes`` None: ``eval.episodes``."""
    if not spread:
        return [actors.evaluator.evaluate.remote(w, subset, episodes) for w, subset in targets]
    threads = actors.plan.evaluator.torch_threads
    return [actors.per_game[games.index(g)].evaluate_own_game.remote(w, threads, episodes)
            for w, subset in targets for g in subset or games]


def _mean(d: dict[str, float]) -> float:
    return sum(d.values()) / len(d) if d else math.nan
