"""The final batch B_i: what a teacher ships to the distiller after its fine-tuning phase."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass
class FinalBatch:
    """The last ``finetune.buffer_rollouts`` rollouts of a phase, time-major ``[T, N, ...]``.

    ``logits`` and ``values`` are the *final* teacher's outputs on ``obs`` (recomputed
    after its last update), which is what the distillation loss regresses onto. Rewards
    and dones ride along so the same record serves as an offline dataset.
    """

    game: str
    game_id: int
    obs: np.ndarray  # uint8 [T, N, C, H, W]
    actions: np.ndarray  # int64 [T, N]
    rewards: np.ndarray  # float32 [T, N], as trained on (clipped for Atari training)
    terminated: np.ndarray  # bool [T, N]
    truncated: np.ndarray  # bool [T, N]
    logits: np.ndarray  # float32 [T, N, A]
    values: np.ndarray  # float32 [T, N]

    @property
    def num_transitions(self) -> int:
        return int(self.obs.shape[0] * self.obs.shape[1])

    def equals(self, other: "FinalBatch") -> bool:
        """Bit-exact equality of every field (used by the Arrow round-trip tests)."""
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
                    return False
            elif a != b:
                return False
        return True
