"""Where ``algo=offline_pd`` gets each game's share of B: one actor per game, two kinds.

* ``DatasetReader`` (``reader:<game>``): streams the game's rows of an expert dataset
  (``byot_ray.dataset``) through Ray Data; batch i is a function of i alone, so a
  restarted reader or a resumed run reads exactly what an uninterrupted one would.
* ``ExpertPlayer`` (``expert:<game>``): a live expert (any ``byot_ray.learning.teachers`` source)
  plays its game and labels every state with its logits and value; with
  ``offline_pd.student_driven`` > 0 the student plays that share of the envs (the expert
  still labels every state: DAgger-style).

Both hand the distiller the same thing: dataset rows (an Arrow table, each frame once)
tagged with the run's game id, plus metrics in the shape a BYOT teacher reports.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np
import pyarrow as pa

from byot_ray.batches.schema import GameLayout
from byot_ray.dataset import DatasetStream, ExpertDataset, TrajectoryRecorder, expert_evaluation
from byot_ray.envs import env_spec, make_vec_env, settings_for
from byot_ray.learning.model_setup import ModelShape, make_model
from byot_ray.learning.teachers import NetworkTeacher, load_teacher
from byot_ray.runtime.common import actor_setup, peak_rss_mb
from byot_ray.runtime.evaluator import GameEvaluation


def rows_per_iteration(cfg, horizon: int) -> int:
    """Dataset rows of ``horizon`` steps that make one B_i of ``finetune.buffer_rollouts`` x
    ``ppo.horizon`` x ``envs.num_envs`` transitions (rounded up to whole rows)."""
    return math.ceil(cfg.finetune.buffer_rollouts * cfg.ppo.horizon * cfg.envs.num_envs / horizon)


def _tag(table: pa.Table, layout: GameLayout, game_id: int) -> pa.Table:
    """The rows in the dataset's schema (Ray Data drops schema metadata), labelled with the
    run's game id (a dataset's may differ: other games, or another order)."""
    schema = dataclasses.replace(layout, game_id=game_id).schema()
    table = table.select(schema.names)
    table = table.set_column(0, "game_id", pa.array(np.full(table.num_rows, game_id, np.int16)))
    return table.cast(schema)


def _metrics(game: str, instance: str, table: pa.Table, horizon: int, read_s: float, **extra) -> dict:
    return {"game": game, "instance": instance, "rollout_s": read_s, "update_s": 0.0, "relabel_s": 0.0,
            "encode_s": 0.0, "transitions": table.num_rows * horizon,
            "bytes_per_transition": table.nbytes / max(1, table.num_rows * horizon),
            "peak_rss_mb": peak_rss_mb(), **extra}


class OfflineSource(GameEvaluation):
    """What both sources share: built like every per-game actor (``runtime.actors``)."""

    role = "source"

    def __init__(self, game: str, game_id: int, cfg_dict: dict, shape: ModelShape, seed: int,
                 torch_threads: int = 1, device: str = "cpu"):
        self.cfg = actor_setup(cfg_dict, torch_threads)
        self.game, self.game_id, self.seed, self.torch_threads = game, game_id, seed, torch_threads
        self.shape = shape
        self.instance = f"{os.getpid()}:{time.time_ns()}"  # a Ray restart is a new process

    def ping(self) -> str:
        return self.game


class DatasetReader(OfflineSource):
    role = "reader"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        cfg, game = self.cfg, self.game
        dataset = ExpertDataset(cfg.offline_pd.dataset)
        self.expert = dataset.manifest(game)["expert_eval"]
        self.stream = DatasetStream(dataset, game, cfg.seed, cfg.offline_pd.rows_per_read,
                                    prefetch=cfg.offline_pd.prefetch)
        self.rows = rows_per_iteration(cfg, self.stream.layout.horizon)

    def expert_evaluation(self) -> dict:
        """The expert's score recorded when the dataset was collected."""
        return self.expert

    def next_batch(self, iteration: int):
        """Rows ``[iteration x R, (iteration + 1) x R)`` of the game's endless seeded
        sequence; returns ``(metrics, table)`` (call with num_returns=2)."""
        t = time.perf_counter()
        table = _tag(self.stream.take(iteration * self.rows, self.rows), self.stream.layout, self.game_id)
        epochs = (iteration + 1) * self.rows / self.stream.total
        return _metrics(self.game, self.instance, table, self.stream.layout.horizon, time.perf_counter() - t,
                        dataset_epochs=epochs), table


class ExpertPlayer(OfflineSource):
    role = "expert"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        cfg, game = self.cfg, self.game
        self.settings = settings_for(cfg, game, train=True)
        spec = env_spec(game, self.settings)
        self.teacher = load_teacher(cfg.expert_checkpoints[game], game, spec, cfg.model.kind,
                                    allow_code=cfg.teachers.allow_code)
        self.layout = GameLayout.of(spec, self.game_id, cfg.ppo.horizon)
        self.driven = round(cfg.offline_pd.student_driven * cfg.envs.num_envs)
        self.student = None
        if self.driven:  # the student as it plays this game (its game id)

            self.student = NetworkTeacher(make_model(cfg, self.shape), self.game_id).eval()
        self.env = None
        self._start_play()

    def _start_play(self) -> None:
        """The expert's one endless play, from its start: envs made and reset with the
        actor's seed, the action sampler seeded alike."""
        if self.env is not None:
            self.env.close()
        self.env = make_vec_env(self.game, self.cfg.envs.num_envs, self.settings, seed=self.seed,
                                num_threads=self.torch_threads)
        self.recorder = TrajectoryRecorder(self.teacher, self.env, self.layout, seed=self.seed,
                                           driver=self.student, driven=self.driven)
        self.chunks = 0  # rollouts played so far

    def expert_evaluation(self) -> dict:
        """The expert's score by the evaluation protocol, with the student's settings and seeds."""
        return expert_evaluation(self.cfg, self.game, self.game_id, self.teacher, self.cfg.seed,
                                 self.cfg.eval.episodes, self.cfg.eval.greedy)

    def next_batch(self, iteration: int, student: dict | None = None):
        """Rollouts ``[iteration x R, (iteration + 1) x R)`` (R = ``finetune.buffer_rollouts``)
        of the expert's one endless seeded play, the envs continuing their episodes across
        iterations; returns ``(metrics, table)`` (num_returns=2). A restarted player or a
        resumed run first replays the rollouts before it, unshipped (costing their env
        steps and inference, no learning), so it hands over exactly what an uninterrupted
        player would: live mode resumes bit-identically, as a dataset does.

        ``student``: the student's weights, which play the driven envs
        (``offline_pd.student_driven``). Earlier students are gone, so such a play cannot be
        replayed: a restarted player or a resumed run starts a fresh play at ``iteration``
        (seeded as at the start); the run continues, not bit-identically."""
        first = iteration * self.cfg.finetune.buffer_rollouts
        if self.driven:
            if student is None:
                raise ValueError(f"{self.game}: offline_pd.student_driven > 0 needs the student's weights")
            self.student.model.load_state_dict(student)
            if self.chunks != first:  # a restart, a resume or a retried iteration
                self._start_play()
                self.chunks = first
        if self.chunks > first:  # asked for an earlier iteration again (a retried one): from the start
            self._start_play()
        t, inference = time.perf_counter(), self.recorder.inference_s  # a replay counts in both
        while self.chunks < first:
            self.recorder.record(self.chunks)
            self.chunks += 1
        tables = [self.recorder.record(self.chunks + k) for k in range(self.cfg.finetune.buffer_rollouts)]
        self.chunks += len(tables)
        table = pa.concat_tables(tables).combine_chunks()
        returns = self.recorder.returns[-self.env.num_envs:]
        extra = {"inference_s": self.recorder.inference_s - inference,
                 "env_steps": float(table.num_rows * self.layout.horizon)}
        if returns:
            extra["train_return"] = float(sum(returns) / len(returns))

        return _metrics(self.game, self.instance, table, self.layout.horizon, time.perf_counter() - t,
                        **extra), table
