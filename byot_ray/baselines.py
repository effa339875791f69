"""The paper's comparison points, in the same runtime, network and env-step budget as BYOT.

* ``ppo_experts``: one single-game PPO agent per game, each trained only on its game
  (the upper reference; its weights can be offline BYOT's experts).
* ``multitask_ppo``: one shared network; every update collects a rollout of every game
  with the current weights and minimises the sum of the per-game PPO losses.
* ``pcgrad``: the same with PCGrad gradient surgery between the games' gradients.

An "iteration" here is ``finetune.updates`` PPO updates, so evaluation, logging and
checkpoints happen at the same env-step marks as BYOT's.
"""

from __future__ import annotations

import sys
import time

from byot_ray.config import Config


def train_baseline(cfg: Config, config_path: str | None = None, progress: bool = True) -> dict:
    import ray
    from tqdm import tqdm

    from byot_ray.runtime.learner import ExpertsKeeper, MultiTaskLearner
    from byot_ray.runtime.session import RunSession

    experts = cfg.algo == "ppo_experts"
    with RunSession(cfg, config_path, central_cls=ExpertsKeeper if experts else MultiTaskLearner) as s:
        state, teachers, central = s.state, s.actors.teachers, s.actors.central
        per_update = cfg.ppo.horizon * cfg.envs.num_envs
        per_iter = cfg.finetune.updates * per_update

        def restore_experts() -> None:  # each expert's own network and Adam, from the keeper
            ray.get([t.set_weights.remote(*ray.get(central.expert.remote(g)))
                     for g, t in zip(s.games, teachers)])

        if experts:
            restore_experts() if s.ckpt is not None else ray.get([t.begin.remote() for t in teachers])
        weights_ref = central.weights.remote()
        bar = tqdm(total=cfg.env_steps_per_game, initial=min(state.env_steps_per_game, cfg.env_steps_per_game),
                   unit=" steps/game", disable=not progress, dynamic_ncols=True, file=sys.stdout)
        while not state.done(cfg):
            t_iter = time.perf_counter()
            logged: dict[str, float] = {}
            if experts:
                try:  # every game's own agent trains N_F updates, all games in parallel
                    teacher_metrics = ray.get([t.train_own.remote() for t in teachers])
                    weights = [t.weights.remote() for t in teachers]
                    opt = [t.optimizer_state.remote() for t in teachers]
                    ray.get(central.keep.remote(s.games, weights, opt))
                except s.central_lost as exc:  # an expert (or the keeper) restarted empty
                    s.restore_central(exc)
                    restore_experts()
                    continue
            else:
                try:  # N_F synchronous updates: rollouts of every game -> one multi-game step
                    for _ in range(cfg.finetune.updates):
                        calls = [t.collect.options(num_returns=2).remote(weights_ref) for t in teachers]
                        teacher_metrics = ray.get([m for m, _ in calls])
                        weights_ref, lm_ref = central.update.options(num_returns=2).remote(*[r for _, r in calls])
                        learner_metrics = ray.get(lm_ref)
                        del calls
                except s.central_lost as exc:
                    weights_ref = s.restore_central(exc)
                    continue
                logged.update({f"learner/{k}": v for k, v in learner_metrics.items()})
            state.iteration += 1
            state.env_steps_per_game += per_iter
            step = state.env_steps_per_game
            logged.update(s.record_train_returns(teacher_metrics))
            iter_s = time.perf_counter() - t_iter
            logged.update({"perf/env_steps_per_s": per_iter * len(s.games) / iter_s, "perf/iteration_s": iter_s})
            s.tracker.log_metrics(logged, step)
            last = state.done(cfg)
            if last or state.iteration % cfg.eval.every_iterations == 0:
                if experts:  # each expert is evaluated on its own game
                    refs = [s.actors.evaluator.evaluate.remote(w, [g]) for g, w in zip(s.games, weights)]
                    result = {g: r for part in ray.get(refs) for g, r in part.items()}
                else:
                    result = ray.get(s.actors.evaluator.evaluate.remote(weights_ref))
                s.log_eval(result, step)
            if last or state.iteration % cfg.checkpoint.every_iterations == 0:
                s.checkpoint()
            bar.update(min(per_iter, cfg.env_steps_per_game - bar.n))
            bar.set_postfix_str(f"it {state.iteration} | {iter_s:.1f}s"
                                + (f" | eval {s.norm} IQM {100 * s.eval_iqm():.1f}%" if state.eval_scores else ""))
        bar.close()
        if state.eval_step != state.env_steps_per_game:
            result = ray.get(s.actors.evaluator.evaluate.remote(weights_ref)) if not experts else {
                g: r for part in ray.get([s.actors.evaluator.evaluate.remote(ray.get(central.expert.remote(g))[0], [g])
                                          for g in s.games]) for g, r in part.items()}
            s.log_eval(result, state.env_steps_per_game)
            s.checkpoint()
        if experts:
            ray.get(central.export.remote(str(s.run_dir / "experts"), state.env_steps_per_game))
            s.say(f"expert checkpoints (offline BYOT's expert_checkpoints) in {s.run_dir / 'experts'}")
        return s.finish()
