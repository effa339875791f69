"""Parameter-centroid ablation (paper Appendix G): BYOT with step 4 replaced by the mean
of the fine-tuned teachers' parameters, to show that distillation, not averaging, is what
merges the games.

The teachers fine-tune and ship nothing (``Teacher.train``); their weights are fetched,
averaged here (``parameter_mean``) and loaded into the central actor, which keeps the
student for checkpoints and evaluation like any other run's.
"""

from __future__ import annotations

import time

import torch

from byot_ray.algorithms.base import IterationResult
from byot_ray.algorithms.byot import BYOT, phase_metrics


def parameter_mean(weights: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The element-wise mean of floating-point tensors; other tensors (counters) from the first."""
    return {k: torch.stack([w[k] for w in weights]).mean(0) if v.is_floating_point() else v.clone()
            for k, v in weights[0].items()}


class Centroid(BYOT):
    name = "centroid"
    distills = False  # the teachers are averaged, not distilled

    def iteration(self) -> IterationResult:
        t = time.perf_counter()
        teacher_metrics = self.run.gather([t.train.remote(self.weights_ref) for t in self.per_game])
        finetune_s = time.perf_counter() - t
        t = time.perf_counter()
        metrics = self.average_teachers()
        average_s = time.perf_counter() - t
        return IterationResult(
            metrics=phase_metrics(teacher_metrics, metrics, finetune_s, average_s, len(self.games)),
            game_metrics=teacher_metrics, summary=f"fine-tune {finetune_s:.1f}s, average {average_s:.1f}s")

    def average_teachers(self) -> dict:
        """Step 4: the student becomes the mean of the fine-tuned teachers' parameters."""
        mean = parameter_mean(self.run.gather([t.weights.remote() for t in self.per_game]))
        self.run.get(self.central.set_weights.remote(mean))
        self.weights_ref = self.central.weights.remote()
        return {}
