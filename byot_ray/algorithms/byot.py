"""Bootstrap Your Own Teacher (paper Algorithm 1), one iteration top to bottom.

1. **Spawn.** The student's weights are one object in the Ray object store; every
   ``Teacher`` (one actor per game, ``teacher:<game>``) receives the same reference and
   copies it into its own network, with a fresh Adam (``finetune.keep_optimizer_state``).
2. **Fine-tune.** Each teacher runs N_F = ``finetune.updates`` PPO updates on its game,
   all games in parallel.
3. **Final batch.** Each teacher returns its metrics and its final batch B_i (its last
   ``finetune.buffer_rollouts`` rollouts with the final teacher's logits and values) as
   an Arrow table that stays in the object store; only references reach the driver.
4. **Distill.** The ``Distiller`` reads every B_i and runs N_D game-balanced steps of
   KL + value regression into the student (N_D = ``distill.steps``, or ``distill.epochs``
   passes over B; ``distill.stop_kl`` ends it early once the student is that close to
   every teacher); its new weights are the next iteration's object.
5. **Evaluate, log, checkpoint.** Done by the loop (``loop.py``) for every algorithm: the
   ``Evaluator`` plays the new student beside the next fine-tuning phase.

``offline_pd.py`` replaces steps 1-3 (the batch source, ``final_batches``: fixed experts
hand over B_i, read or played) and ``centroid.py`` replaces step 4 (the fine-tuned
teachers' parameters are averaged instead of distilled, so no final batch is shipped).
"""

from __future__ import annotations

import time

from byot_ray.algorithms.base import Algorithm, IterationResult
from byot_ray.learning.distill import annealed_lr
from byot_ray.runtime.distiller import Distiller
from byot_ray.runtime.teacher import Teacher


class BYOT(Algorithm):
    name = "byot"
    game_actor = Teacher
    central_actor = Distiller
    spawns_teachers = True
    distills = True

    def start(self, resumed: bool) -> None:
        self.weights_ref = self.central.weights.remote()  # theta_hat, one object for every teacher

    def restored(self) -> None:
        self.weights_ref = self.central.weights.remote()

    def iteration(self) -> IterationResult:
        t = time.perf_counter()
        teacher_metrics, final_batches = self.final_batches()  # 1-3: spawn, fine-tune, final batch
        finetune_s = time.perf_counter() - t
        t = time.perf_counter()
        distill_metrics = self.distill(final_batches)  # 4: distill every B_i into the student
        distill_s = time.perf_counter() - t
        del final_batches  # frees the final batches in the object store
        return IterationResult(
            metrics=phase_metrics(teacher_metrics, distill_metrics, finetune_s, distill_s, len(self.games)),
            game_metrics=teacher_metrics, summary=f"fine-tune {finetune_s:.1f}s, distill {distill_s:.1f}s")

    def final_batches(self) -> tuple[list[dict], list]:
        """Where each game's B_i comes from (steps 1-3: spawn and fine-tune every teacher in
        parallel, each shipping its final batch): ``(metrics per game, final batch refs)``."""
        calls = [t.finetune.options(num_returns=2).remote(self.weights_ref) for t in self.per_game]
        return self.run.gather([m for m, _ in calls]), [table for _, table in calls]

    def distill(self, final_batches: list) -> dict:
        """Step 4: N_D distillation steps on the union of the B_i; the new student's
        weights stay in the object store for the next spawn. With ``distill.anneal_lr`` the
        learning rate falls with the env steps spent before this iteration."""
        lr = None
        if self.cfg.distill.anneal_lr:
            lr = annealed_lr(self.cfg.distill.lr, self.run.state.env_steps_per_game, self.cfg.env_steps_per_game)
        self.weights_ref, metrics_ref = self.central.distill.options(num_returns=2).remote(final_batches, None, lr)
        return self.run.get_outputs(metrics_ref, self.weights_ref)

    def eval_targets(self):
        return [(self.weights_ref, None)]


def phase_metrics(teacher_metrics: list[dict], distill_metrics: dict, finetune_s: float,
                  distill_s: float, num_games: int) -> dict[str, float]:
    """What an iteration logs: per-game PPO and distillation statistics, and where the
    time went (the slowest teacher bounds each phase)."""
    out = {}
    for m in teacher_metrics:
        out.update({f"train/{k}/{m['game']}": v for k, v in m.items() if k.startswith("ppo/")})
    out.update({f"distill/{k}": v for k, v in distill_metrics.items()
                if k.startswith(("kl/", "kl_before/", "value_loss/", "agree/", "agree_before/"))})
    if "peak_rss_mb" in distill_metrics:
        out["perf/peak_rss_mb/distiller"] = distill_metrics["peak_rss_mb"]
    if "steps" in distill_metrics:  # N_D actually run (less than the budget with distill.stop_kl)
        out["distill/steps"] = distill_metrics["steps"]
    if "lr" in distill_metrics:  # the student's learning rate (falling with distill.anneal_lr)
        out["distill/lr"] = distill_metrics["lr"]
    if all("encode_s" in m for m in teacher_metrics):  # the teachers shipped final batches
        out["perf/ship_s"] = distill_metrics.get("load_s", 0.0) + max(m["encode_s"] for m in teacher_metrics)
        out["perf/bytes_per_transition"] = sum(m["bytes_per_transition"] for m in teacher_metrics) / num_games
    out.update({
        "perf/finetune_s": finetune_s,
        "perf/distill_s": distill_s,
        "perf/distill_step_s": distill_metrics.get("step_s", 0.0),
        "perf/distill_measure_s": distill_metrics.get("measure_s", 0.0),
        "perf/teacher_rollout_s": max(m["rollout_s"] for m in teacher_metrics),
        "perf/teacher_update_s": max(m["update_s"] for m in teacher_metrics),
        "perf/teacher_inference_s": max(m.get("inference_s", 0.0) for m in teacher_metrics),
        "perf/peak_rss_mb/teacher": max(m.get("peak_rss_mb", 0.0) for m in teacher_metrics),
        "perf/teacher_compute_s": max(m["rollout_s"] + m["update_s"] + m["relabel_s"] for m in teacher_metrics),
    })
    return out
