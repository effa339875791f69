"""``python -m byot_ray.main [--config FILE] [key=value ...]`` — BYOT on Ray, top to bottom.

The loop below is the paper's Algorithm 1, one iteration per pass:

1. **Spawn.** The student's weights are one object in the Ray object store; every
   ``TeacherWorker`` (one actor per game, ``teacher:<game>``) receives the same reference.
2. **Fine-tune.** Each teacher copies the weights and runs N_F PPO updates on its game,
   all games in parallel.
3. **Final batch.** Each teacher returns its metrics and its final batch B_i as an Arrow
   table that stays in the object store.
4. **Distill.** The ``Distiller`` reads every B_i and runs N_D game-balanced distillation
   steps; its new weights become the next iteration's object.
5. **Evaluate, log, checkpoint.** The ``Evaluator`` plays the new student while the next
   fine-tuning phase runs; MLflow gets every metric with step = env steps per game.

``algo=offline`` runs the same loop with fixed expert teachers that only collect data;
``algo=centroid`` replaces step 4 by averaging the teachers' parameters (paper App. G).
The gradient-space baselines (``multitask_ppo``, ``pcgrad``) and ``ppo_experts`` live in
``byot_ray.baselines``.

Without ``RAY_ADDRESS`` a local Ray is started; with it (or under ``ray job submit``) the
same command runs on that cluster. A crashed worker is restarted by Ray and its task
retried; a crashed distiller or driver continues from the last checkpoint.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from byot_ray.config import Config, ConfigError, load_config

DEFAULT_CONFIG = "configs/default.yaml"


def steps_per_iteration(cfg: Config) -> int:
    """Env steps each game takes in one iteration."""
    rollouts = cfg.finetune.buffer_rollouts if cfg.algo == "offline" else cfg.finetune.updates
    return rollouts * cfg.ppo.horizon * cfg.envs.num_envs


def train(cfg: Config, config_path: str | None = None, progress: bool = True) -> dict:
    """Run BYOT (or ``offline`` / ``centroid``) to the budget; returns the final results."""
    import ray
    from tqdm import tqdm

    from byot_ray.runtime.session import RunSession

    if cfg.algo in ("multitask_ppo", "pcgrad", "ppo_experts"):
        from byot_ray.baselines import train_baseline
        return train_baseline(cfg, config_path, progress)

    with RunSession(cfg, config_path) as s:
        state, teachers, distiller = s.state, s.actors.teachers, s.actors.central
        expert_refs = _expert_weights(cfg, s.games) if cfg.algo == "offline" else None
        weights_ref = distiller.weights.remote()  # theta_hat, one object for every teacher
        per_iter = steps_per_iteration(cfg)
        pending_eval = None  # (result ref, step) of the evaluation running in the background
        bar = tqdm(total=cfg.env_steps_per_game, initial=min(state.env_steps_per_game, cfg.env_steps_per_game),
                   unit=" steps/game", disable=not progress, dynamic_ncols=True, file=sys.stdout)
        while not state.done(cfg):
            t_iter = time.perf_counter()

            # 1-3. spawn + fine-tune every teacher in parallel; B_i stay in the object store
            if cfg.algo == "offline":
                calls = [t.finetune.options(num_returns=2).remote(expert_refs[g], None, False)
                         for g, t in enumerate(teachers)]
            else:
                calls = [t.finetune.options(num_returns=2).remote(weights_ref) for t in teachers]
            table_refs = [table for _, table in calls]
            teacher_metrics = ray.get([m for m, _ in calls])
            finetune_s = time.perf_counter() - t_iter
            if pending_eval is not None and ray.wait([pending_eval[0]], timeout=0)[0]:
                s.log_eval(ray.get(pending_eval[0]), pending_eval[1])
                pending_eval = None

            # 4. distill every B_i into the student (centroid ablation: average the teachers)
            t = time.perf_counter()
            try:
                if cfg.algo == "centroid":
                    weights_ref, dm_ref = distiller.centroid.options(num_returns=2).remote(
                        *[teacher.weights.remote() for teacher in teachers])
                else:
                    weights_ref, dm_ref = distiller.distill.options(num_returns=2).remote(table_refs)
                distill_metrics = ray.get(dm_ref)
            except s.central_lost as exc:
                weights_ref = s.restore_central(exc)
                continue
            distill_s = time.perf_counter() - t
            del table_refs, calls  # frees the final batches in the object store
            state.iteration += 1
            state.env_steps_per_game += per_iter
            step = state.env_steps_per_game

            # 5. log; evaluate while the next phase runs; checkpoint
            iter_s = time.perf_counter() - t_iter
            logged = s.record_train_returns(teacher_metrics)
            for g, m in zip(s.games, teacher_metrics):
                logged.update({f"train/{k}/{g}": v for k, v in m.items() if k.startswith("ppo/")})
            logged.update({f"distill/{k}": v for k, v in distill_metrics.items()
                           if k.startswith(("kl/", "kl_before/", "value_loss/"))})
            logged.update({
                "perf/env_steps_per_s": per_iter * len(s.games) / iter_s,
                "perf/finetune_s": finetune_s,
                "perf/distill_s": distill_s,
                "perf/ship_s": distill_metrics.get("load_s", 0.0) + max(m["encode_s"] for m in teacher_metrics),
                "perf/bytes_per_transition": sum(m["bytes_per_transition"] for m in teacher_metrics) / len(s.games),
                "perf/distill_step_s": distill_metrics.get("step_s", 0.0),
                "perf/distill_measure_s": distill_metrics.get("measure_s", 0.0),
                "perf/teacher_rollout_s": max(m["rollout_s"] for m in teacher_metrics),
                "perf/teacher_update_s": max(m["update_s"] for m in teacher_metrics),
                "perf/teacher_compute_s": max(m["rollout_s"] + m["update_s"] + m["relabel_s"]
                                              for m in teacher_metrics),
                "perf/iteration_s": iter_s,
            })
            s.tracker.log_metrics(logged, step)
            last = state.done(cfg)
            if last or state.iteration % cfg.eval.every_iterations == 0:
                if pending_eval is not None:
                    s.log_eval(ray.get(pending_eval[0]), pending_eval[1])
                pending_eval = (s.actors.evaluator.evaluate.remote(weights_ref), step)
                if last or not cfg.eval.overlap:
                    s.log_eval(ray.get(pending_eval[0]), step)
                    pending_eval = None
            if last or state.iteration % cfg.checkpoint.every_iterations == 0:
                s.checkpoint()
            bar.update(min(per_iter, cfg.env_steps_per_game - bar.n))
            bar.set_postfix_str(
                f"it {state.iteration} | finetune {finetune_s:.1f}s distill {distill_s:.1f}s | "
                f"train return {_mean(state.train_returns):.2f}"
                + (f" | eval {s.norm} IQM {100 * s.eval_iqm():.1f}%" if state.eval_scores else ""))
        bar.close()
        if pending_eval is not None:
            s.log_eval(ray.get(pending_eval[0]), pending_eval[1])
        if state.eval_step != state.env_steps_per_game:  # resumed after the last iteration
            s.log_eval(ray.get(s.actors.evaluator.evaluate.remote(weights_ref)), state.env_steps_per_game)
            s.checkpoint()
        return s.finish()


def _mean(d: dict[str, float]) -> float:
    return sum(d.values()) / len(d) if d else math.nan


def _expert_weights(cfg: Config, games: list[str]) -> list:
    """Offline BYOT: each game's expert weights (from an ``algo=ppo_experts`` run), one
    object each."""
    import ray

    from byot_ray.runtime.checkpoint import load_checkpoint

    missing = [g for g in games if g not in cfg.expert_checkpoints]
    if missing:
        raise ConfigError(f"expert_checkpoints: no checkpoint for {missing}")
    return [ray.put(load_checkpoint(cfg.expert_checkpoints[g])["student"]) for g in games]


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
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="dotted overrides of any config key, e.g. ppo.clip=0.2 games=[breakout]")
    return p.parse_args(argv)


def cli(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    path = find_config(args.config)
    try:
        cfg = load_config(path, args.overrides)
    except ConfigError as exc:
        print(f"byot_ray: config error: {exc}", file=sys.stderr)
        return 2
    from byot_ray.envs import UnknownGameError
    from byot_ray.runtime.checkpoint import CheckpointError
    from byot_ray.runtime.planner import PlacementError

    try:
        train(cfg, path, progress=not args.no_progress)
    except (ConfigError, PlacementError, CheckpointError, UnknownGameError) as exc:
        print(f"byot_ray: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli())
