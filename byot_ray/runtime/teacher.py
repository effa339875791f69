"""Teacher: one Ray actor per game (``teacher:<game>`` in the dashboard), BYOT's phase 1.

Each iteration it is handed the student's weights (one object shared by every teacher),
copies them (spawn), fine-tunes N_F PPO updates and returns its metrics plus the final
batch as an Arrow table, which Ray keeps in the object store until the distiller reads it
(``finetune``); or only its metrics, its weights staying here for whoever asks for them
(``train``: the centroid ablation averages weights and ships no batch).
"""

from __future__ import annotations

import time

import torch

from byot_ray.batches.schema import encode_final_batch, num_transitions
from byot_ray.batches.wire import bytes_per_transition, serialize_table
from byot_ray.learning.ppo import FinetuneResult
from byot_ray.runtime.common import peak_rss_mb
from byot_ray.runtime.game_worker import GameWorker


class Teacher(GameWorker):
    role = "teacher"

    def finetune(self, student_state: dict[str, torch.Tensor], updates: int | None = None):
        """Spawn from ``student_state``, fine-tune N_F (or ``updates``) PPO updates, and
        return ``(metrics, final_batch_table)`` (call with num_returns=2)."""
        self.finetuner.load_student(student_state)
        return self._ship(self.finetuner.run(updates, train=True))

    def train(self, student_state: dict[str, torch.Tensor], updates: int | None = None) -> dict:
        """Spawn from ``student_state`` and fine-tune N_F (or ``updates``) PPO updates, shipping
        nothing: returns the metrics; the fine-tuned weights are ``weights()``."""
        self.finetuner.load_student(student_state)
        result = self.finetuner.run(updates, train=True, final_batch=False)
        return dict(result.metrics, game=self.game, instance=self.instance, peak_rss_mb=peak_rss_mb())

    def _ship(self, result: FinetuneResult):
        t = time.perf_counter()
        table = encode_final_batch(result.final_batch, self.env.spec.frame_stack)
        bpt, transitions = bytes_per_transition(table), num_transitions(table)
        if self.cfg.distill.ship_compression != "none":
            table = serialize_table(table, compression=self.cfg.distill.ship_compression)
            bpt = table.size / transitions
        metrics = dict(result.metrics, game=self.game, instance=self.instance, encode_s=time.perf_counter() - t,
                       bytes_per_transition=bpt, transitions=transitions, peak_rss_mb=peak_rss_mb())
        return metrics, table
