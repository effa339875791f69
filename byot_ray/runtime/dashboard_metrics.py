"""A run's progress as Ray metrics (``ray.util.metrics``), beside the MLflow ones.

Why: MLflow shows a run after the fact and per run; the Ray dashboard's Metrics tab
(Prometheus + Grafana) shows the cluster live, next to Ray's own CPU, memory and object
store charts, so a slow phase or a stalled game can be seen against what the cluster is
doing at that moment. The values are not computed here: :meth:`RunMetrics.record` is
handed the very dict the driver has just logged to MLflow and picks its keys out of it,
so there is one source of truth. It only observes: no random numbers, nothing sent to
the actors, and a metric that fails to record is said once and never fails the run.

Metrics (Ray prefixes ``ray_`` in the Prometheus export and Ray 2.61 appends the unit
suffix ``_1``, so ``byot_env_steps`` is scraped as ``ray_byot_env_steps_1``), all
gauges holding the last value logged:

* ``byot_env_steps`` {game}: env steps per game so far (the MLflow step);
* ``byot_train_return`` {game}: ``train/return/<game>``, the mean training return;
* ``byot_phase_seconds`` {phase}: seconds of the last ``finetune`` (``perf/finetune_s``),
  ``ship`` (``perf/ship_s``), ``distill`` (``perf/distill_s``), ``evaluate``
  (``perf/eval_s``, summed over games) and whole ``iteration`` (``perf/iteration_s``);
* ``byot_distill_kl`` {game}: ``distill/kl/<game>``, the KL left after distillation.

An algorithm logs only the keys it has (e.g. multi-task PPO has no distillation KL), so
only those series appear.
"""

from __future__ import annotations

import sys

ENV_STEPS, TRAIN_RETURN, PHASE_SECONDS, DISTILL_KL = ("byot_env_steps", "byot_train_return",
                                                      "byot_phase_seconds", "byot_distill_kl")
PHASE_KEYS = {"perf/finetune_s": "finetune", "perf/ship_s": "ship", "perf/distill_s": "distill",
              "perf/eval_s": "evaluate", "perf/iteration_s": "iteration"}
PER_GAME_KEYS = {"train/return/": TRAIN_RETURN, "distill/kl/": DISTILL_KL}


class RunMetrics:
    """The run's Ray gauges, fed from the driver's MLflow dicts (:meth:`record`)."""

    def __init__(self, games: list[str]):
        from ray.util.metrics import Gauge  # deferred: Ray (1.1 s) only once a run has it

        self.games = list(games)
        self.gauges = {
            ENV_STEPS: Gauge(ENV_STEPS, "byot_ray: env steps per game so far", tag_keys=("game",)),
            TRAIN_RETURN: Gauge(TRAIN_RETURN, "byot_ray: mean training return (train/return/<game>)",
                                tag_keys=("game",)),
            PHASE_SECONDS: Gauge(PHASE_SECONDS, "byot_ray: seconds of the last phase (perf/<phase>_s)",
                                 tag_keys=("phase",)),
            DISTILL_KL: Gauge(DISTILL_KL, "byot_ray: KL left after distillation (distill/kl/<game>)",
                              tag_keys=("game",)),
        }
        self.failed = False

    @classmethod
    def for_run(cls, games: list[str]) -> "RunMetrics | None":
        """The gauges, or None in Ray Client mode (``ray://``), whose driver has no core
        worker of its own to export them."""
        import ray  # deferred: see Gauge above

        if ray.util.client.ray.is_connected():
            return None
        return cls(games)

    def record(self, metrics: dict[str, float], step: int | None = None) -> None:
        """Set the gauges from ``metrics`` (a dict just given to MLflow) and, with ``step``
        (env steps per game, an iteration's step), ``byot_env_steps`` of every game."""
        if self.failed:
            return
        try:
            if step is not None:
                for g in self.games:
                    self.gauges[ENV_STEPS].set(step, tags={"game": g})
            for key, value in metrics.items():
                if value is None or value != value:  # NaN: MLflow drops it too
                    continue
                if key in PHASE_KEYS:
                    self.gauges[PHASE_SECONDS].set(value, tags={"phase": PHASE_KEYS[key]})
                    continue
                for prefix, name in PER_GAME_KEYS.items():
                    if key.startswith(prefix) and key[len(prefix):] in self.games:
                        self.gauges[name].set(value, tags={"game": key[len(prefix):]})
        except Exception as exc:  # an observer never fails the run
            self.failed = True
            print(f"[byot_ray] Ray dashboard metrics stopped: {type(exc).__name__}: {exc}",
                  file=sys.stderr, flush=True)
