"""Distiller actor: holds the student, consumes the teachers' final batches, runs N_D
game-balanced distillation steps and hands back the new weights.

On a cluster with a GPU it is placed there (the planner gives it one); otherwise it
runs on CPU with the threads the teachers leave idle while they wait. Final batches
arrive as Arrow tables in the object store and are read either straight from Arrow or
through Ray Data (``distill.loader``); both paths rebuild the frame stacks here, on the
receiving side.
"""

from __future__ import annotations

import time

import pyarrow as pa
import torch

from byot_ray.batches.schema import decode_rows, layout_of
from byot_ray.batches.wire import deserialize_table
from byot_ray.learning.distill import GameData, PolicyDistiller
from byot_ray.learning.model_setup import ModelShape, learner_options, make_model, state_dict_cpu, to_cpu
from byot_ray.runtime.common import CentralActor, actor_setup, peak_rss_mb


def game_data(table: pa.Table) -> GameData:
    """Rows of one game (a teacher's final batch, or expert-dataset rows for
    ``algo=offline_pd``: one schema, ``byot_ray.batches.schema``) as its distillation data."""
    layout = layout_of(table)
    d = decode_rows(table, layout)
    return GameData(layout.game, layout.game_id, torch.from_numpy(d.obs), torch.from_numpy(d.logits),
                    torch.from_numpy(d.values))


def load_arrow(table_refs: list) -> list[GameData]:
    """Final batches straight from the object store: one ``ray.get``, then decode
    (a compressed IPC buffer, see ``distill.ship_compression``, is unpacked first)."""
    # deferred, as in every actor module: an algorithm's declaration names this class and a
    # config check imports it, which must not import Ray (1.1 s, measured)
    import ray

    return [game_data(deserialize_table(t) if isinstance(t, pa.Buffer) else t)
            for t in ray.get(list(table_refs))]


def load_ray_data(table_refs: list) -> list:
    """Final batches through Ray Data: ``from_arrow_refs`` keeps each table as one block,
    and ``iter_batches(batch_size=None)`` yields blocks whole, so each one's stacks
    rebuild like a table (rows are self-contained, so a re-sliced block decodes as well)."""
    import ray.data  # deferred: 5.0 s to import (measured), only with distill.loader=ray_data

    ray.data.DataContext.get_current().enable_progress_bars = False
    ds = ray.data.from_arrow_refs(list(table_refs))
    decoded = [game_data(block) for block in
               ds.iter_batches(batch_size=None, batch_format="pyarrow", prefetch_batches=1)]
    return sorted(decoded, key=lambda d: d.game_id)  # Ray Data need not keep block order


class Distiller(CentralActor):
    role = "distiller"

    def __init__(self, cfg_dict: dict, shape: ModelShape, seed: int, torch_threads: int = 1,
                 device: str | None = None):
        cfg = actor_setup(cfg_dict, torch_threads)
        self.cfg = cfg
        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        torch.manual_seed(seed)
        self.model = make_model(cfg, shape)
        self.core = PolicyDistiller(self.model, cfg.distill, self.device, seed=seed, **learner_options(cfg))

    # ----------------------------------------------------------------- weights and state

    def weights(self) -> dict[str, torch.Tensor]:
        return state_dict_cpu(self.model)

    def get_state(self) -> dict:
        """Student weights and the student optimizer, for checkpoints."""
        self.require_live()
        return {"student": self.weights(),
                "optimizer": to_cpu(self.core.optimizer.state_dict()),
                "distill_rng": self.core.generator.get_state()}

    def set_weights(self, weights: dict[str, torch.Tensor]) -> None:
        """The student becomes ``weights`` (its optimizer state is kept): an algorithm that
        computes the student elsewhere, e.g. the centroid ablation's mean of the teachers."""
        self.require_live()
        self.model.load_state_dict(weights)

    def set_state(self, state: dict) -> None:
        self.model.load_state_dict(state["student"])
        self.core.optimizer.load_state_dict(state["optimizer"])
        if "distill_rng" in state:
            self.core.generator.set_state(state["distill_rng"])
        self.live = True

    # ----------------------------------------------------------------- phase 2

    def _load(self, table_refs: list) -> tuple[list[GameData], float]:
        t = time.perf_counter()
        loader = self.cfg.distill.loader
        data = load_arrow(table_refs) if loader == "arrow" else load_ray_data(table_refs)
        return data, time.perf_counter() - t

    def distill(self, table_refs: list, steps: int | None = None, lr: float | None = None):
        """BYOT phase 2 (at learning rate ``lr``: None, the optimizer's). Returns
        ``(new_weights, metrics)``; call with num_returns=2 so the weights stay in the
        object store for the next spawn."""
        self.require_live()
        data, load_s = self._load(table_refs)
        out = self.core.distill(data, steps, lr)
        metrics = {"load_s": load_s, "distill_s": out["distill_s"], "step_s": out["step_s"],
                   "measure_s": out["measure_s"],
                   "samples_per_s": out["samples_per_s"], "samples": out["samples"],
                   "steps": out["steps"], "stopped_early": float(out["stopped_early"]), "lr": out["lr"],
                   "transitions": int(sum(len(d) for d in data)), "peak_rss_mb": peak_rss_mb()}
        for g, game in enumerate(out["games"]):
            metrics[f"kl/{game}"] = float(out["kl"][g])
            metrics[f"kl_before/{game}"] = float(out["kl_before"][g])
            metrics[f"value_loss/{game}"] = float(out["value_loss"][g])
            metrics[f"agree/{game}"] = float(out["agree"][g])
            metrics[f"agree_before/{game}"] = float(out["agree_before"][g])
        return self.weights(), metrics


__all__ = ["Distiller", "load_arrow", "load_ray_data"]
