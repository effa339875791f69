"""Parameter-centroid ablation (paper Appendix G): BYOT with step 4 replaced by the mean
of the fine-tuned teachers' parameters, to show that distillation, not averaging, is what
merges the games."""

from __future__ import annotations

import ray

from byot_ray.algorithms.base import get_outputs
from byot_ray.algorithms.byot import BYOT


class Centroid(BYOT):
    name = "centroid"
    distills = False  # the teachers are averaged, not distilled

    def distill(self, final_batches: list) -> dict:
        self.weights_ref, metrics_ref = self.central.centroid.options(num_returns=2).remote(
            *[teacher.weights.remote() for teacher in self.per_game])
        return get_outputs(metrics_ref, self.weights_ref)
