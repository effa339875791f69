"""Offline multi-game policy distillation (paper Sec. V-B): one student from fixed experts.

Each iteration, top to bottom:

1. **B_i per game.** Every game's actor hands over ``finetune.buffer_rollouts`` x
   ``ppo.horizon`` x ``envs.num_envs`` transitions labelled with its expert's logits and
   value: read from an expert dataset (``offline_pd.dataset``: a ``DatasetReader``
   streaming it through Ray Data) or played live by the expert (``expert_checkpoints``:
   an ``ExpertPlayer``; any teacher of ``byot_ray.learning.teachers``, RLlib's included). Live,
   ``offline_pd.student_driven`` > 0 has the current student play that share of the
   envs while the expert labels every state (DAgger-style: the student also learns the
   expert's answer where its own play leads, which a fixed dataset never shows it).
2. **Distill.** The ``Distiller`` runs N_D game-balanced steps of KL + value regression
   into the student, exactly BYOT's phase 2 (``distill.*``).
3. **Evaluate, log, checkpoint**, by the loop. Each evaluation also logs the student's
   recovery of its experts: ``eval/recovery/<game>`` = student score / expert score, its
   mean ``eval/recovery_mean``, and the normalised form ``eval/recovery_<ens|hns>/<game>``
   = normalised student / normalised expert (= (student - random) / (expert - random)),
   with ``eval/recovery_<ens|hns>_mean``. The experts' scores are their evaluation by the
   same protocol: recorded in the dataset, or played at the start of a live run.
"""

from __future__ import annotations

import math

from byot_ray.algorithms.byot import BYOT
from byot_ray.config import Config, ConfigError
from byot_ray.dataset import DatasetError, ExpertDataset
from byot_ray.envs import env_spec, settings_for
from byot_ray.learning.teachers import TeacherError, load_teacher
from byot_ray.reporting.scoring import recovery_metrics
from byot_ray.runtime.offline_sources import DatasetReader, ExpertPlayer, rows_per_iteration

__all__ = ["OfflinePD"]


class OfflinePD(BYOT):
    name = "offline_pd"
    game_actor = ExpertPlayer  # or DatasetReader: see game_actor_for
    spawns_teachers = False
    trains_per_game = False  # experts only collect: buffer_rollouts may exceed N_F

    @classmethod
    def game_actor_for(cls, cfg: Config) -> type:
        return DatasetReader if cfg.offline_pd.dataset else ExpertPlayer

    @classmethod
    def cpus_outside_plan(cls, cfg: Config) -> float:
        """Ray Data lists and reads the dataset's files in tasks of 1 CPU each, which must
        find a CPU outside the run's placement group."""
        return max(1.0 if cfg.offline_pd.dataset else 0.0, super().cpus_outside_plan(cfg))

    @classmethod
    def steps_per_iteration(cls, cfg: Config) -> int:
        """Transitions per game distilled each iteration (played live, or read)."""
        if not cfg.offline_pd.dataset:
            return cfg.finetune.buffer_rollouts * cfg.ppo.horizon * cfg.envs.num_envs
        horizon = ExpertDataset(cfg.offline_pd.dataset).meta["horizon"]
        return rows_per_iteration(cfg, horizon) * horizon

    @classmethod
    def check_config(cls, cfg: Config) -> None:
        super().check_config(cfg)
        if cfg.offline_pd.dataset and cfg.expert_checkpoints:
            raise ConfigError("expert_checkpoints: algo=offline_pd reads its experts' data from "
                              "offline_pd.dataset; set one of the two, not both")
        if not cfg.offline_pd.dataset and not cfg.expert_checkpoints:
            raise ConfigError("offline_pd.dataset: algo=offline_pd needs a dataset (python -m byot_ray.dataset "
                              "collect) or live experts (expert_checkpoints: game -> teacher)")
        if cfg.offline_pd.student_driven and cfg.offline_pd.dataset:
            raise ConfigError("offline_pd.student_driven: the student can only play beside live experts "
                              "(expert_checkpoints); a dataset's states are fixed. Set it to 0 or drop offline_pd.dataset")
        if cfg.ppo.target_kl is not None:
            raise ConfigError("ppo.target_kl: algo=offline_pd runs no PPO updates; leave it null")

    @classmethod
    def load_inputs(cls, cfg: Config, games: list[str]):
        """Check the dataset (its fit to this run, every file's checksum) or load every
        live teacher once, before Ray starts, so a bad input fails in a second."""
        if cfg.offline_pd.dataset:
            try:
                dataset = ExpertDataset(cfg.offline_pd.dataset)
                dataset.check_run(cfg, games)
                for g in games:
                    dataset.verify(g)
            except DatasetError as exc:
                raise ConfigError(f"offline_pd.dataset: {exc}") from None
            return None
        missing = [g for g in games if g not in cfg.expert_checkpoints]
        if missing:
            raise ConfigError(f"expert_checkpoints: no teacher for {missing}")
        for g in games:
            try:
                load_teacher(cfg.expert_checkpoints[g], g, env_spec(g, settings_for(cfg, g, train=True)),
                             cfg.model.kind, allow_code=cfg.teachers.allow_code)
            except TeacherError as exc:
                raise ConfigError(str(exc)) from None
        return None

    def start(self, resumed: bool) -> None:
        super().start(resumed)
        evaluations = self.run.gather([a.expert_evaluation.remote() for a in self.per_game])
        self.expert_scores = {g: e["score"] for g, e in zip(self.games, evaluations)}
        self.run.say("experts' evaluation scores: " + ", ".join(
            f"{g} {s:.3f}" for g, s in self.expert_scores.items()))
        self.run.log_metrics({f"eval/expert_score/{g}": s for g, s in self.expert_scores.items()}, 0)

    def final_batches(self) -> tuple[list[dict], list]:
        """Step 1, the batch source: every game's B_i, read by its dataset reader or played by
        its expert (nothing fine-tunes)."""
        i = self.run.state.iteration
        student = (self.weights_ref,) if self.cfg.offline_pd.student_driven else ()  # it plays beside its experts
        calls = [a.next_batch.options(num_returns=2).remote(i, *student) for a in self.per_game]
        return self.run.gather([m for m, _ in calls]), [table for _, table in calls]

    def eval_metrics(self, result: dict[str, dict]) -> dict[str, float]:
        return recovery_metrics({g: r["score"] for g, r in result.items()}, self.expert_scores,
                                self.run.norm, self.games)

    def finish(self) -> None:
        last = self.run.last_eval()
        m = self.eval_metrics(last["games"]) if last else {}
        norm = self.run.norm
        lines = [f"{g}: {100 * m.get(f'eval/recovery/{g}', math.nan):.1f}% of the expert's score "
                 f"({100 * m.get(f'eval/recovery_{norm}/{g}', math.nan):.1f}% {norm.upper()}-based)"
                 for g in self.games]
        self.run.say("recovery of the experts:\n  " + "\n  ".join(lines) +
                     f"\n  mean {100 * m.get('eval/recovery_mean', math.nan):.1f}% "
                     f"({100 * m.get(f'eval/recovery_{norm}_mean', math.nan):.1f}% {norm.upper()}-based)")
