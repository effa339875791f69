"""Typed, validated configuration: the one place every knob of byot_ray lives.

A config is a tree of dataclasses. YAML files (read with ``yaml.safe_load``) and
``key=value`` command-line overrides are merged onto the defaults; any unknown key,
wrong type or out-of-range value raises :class:`ConfigError` naming the dotted key and
the expected form, before any work starts.

Every leaf key is declared with :func:`key`: its default, what it does and, for numbers,
the range it accepts and why. The validator and :func:`key_reference` (the configuration
reference) read that one declaration, so a key's documented bound is the enforced one.

Defaults are the paper's Table I (hyperparameters) and Table III (Atari wrappers).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import yaml

# the registry names each algorithm by import path; its class (imported when a config is
# checked) builds on this module, so validation imports no Ray and no cycle
from byot_ray import algorithms, seeding


class ConfigError(ValueError):
    """A config value or key that cannot be used; the message names the dotted key."""


# --------------------------------------------------------------------------- declaring keys


@dataclass(frozen=True)
class Bound:
    """A numeric key's accepted values: an interval (ends closed or open), plus null and
    special values where those have a meaning of their own (e.g. ``-1``: planned)."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    null: str | None = None  # what null means, where null is accepted
    special: tuple[tuple[float, str], ...] = ()  # (value, what it means)

    def admits(self, value: Any) -> bool:
        if value is None:
            return self.null is not None
        if any(value == v for v, _ in self.special):
            return True
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def interval(self) -> str:
        return (f"{'(' if self.low_open else '['}{_num(self.low)}, "
                f"{_num(self.high)}{')' if self.high_open else ']'}")

    def text(self) -> str:
        """The accepted values in words, as error messages and the reference say them."""
        parts = [f"null ({self.null})"] if self.null is not None else []
        parts += [f"{_num(v)} ({meaning})" for v, meaning in self.special]
        return " or ".join(parts + [f"a value in {self.interval()}"])


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e7 else f"{x:g}"


_INTERVAL = re.compile(r"([\[(])\s*(\S+)\s*,\s*(\S+)\s*([\])])")


def bound(text: str, null: str | None = None, special: dict[float, str] | None = None) -> Bound:
    """``bound("(0, 1]")``: the interval in the usual notation."""
    m = _INTERVAL.fullmatch(text.strip())
    if m is None:
        raise ValueError(f"bound {text!r}: expected an interval such as [1, 4096] or (0, 1]")
    return Bound(float(m[2]), float(m[3]), m[1] == "(", m[4] == ")", null, tuple((special or {}).items()))


def key(default: Any = dataclasses.MISSING, doc: str = "", limits: str | None = None, *, why: str = "",
        null: str | None = None, special: dict[float, str] | None = None, allowed: str = "",
        factory: Any = dataclasses.MISSING) -> Any:
    """A config field with its documentation: ``doc`` (what it does), ``limits`` (the
    accepted interval of a numeric key, with ``null`` / ``special`` values), ``why`` (the
    reason for that bound) and ``allowed`` (the accepted values in words, where no interval
    says it)."""
    meta = {"doc": doc, "bound": bound(limits, null, special) if limits else None, "why": why,
            "allowed": allowed}
    return field(default=default, default_factory=factory, metadata=meta)


def section(factory: Any, doc: str = "") -> Any:
    """A field holding a section (a dataclass of keys)."""
    return field(default_factory=factory, metadata={"doc": doc, "section": True})


_STEPS = "[1, 1e12]"
_STEPS_WHY = "a count of env steps, iterations or updates: any a run can reach"
_RATE = "(0, 1]"
_RATE_WHY = "a step size above 1 diverges with Adam at any scale of loss"
_EPS_WHY = "Adam's denominator guard: 0 divides by zero, above 1 it swamps the gradient's scale"
_PROB_WHY = "a probability"
_CPUS = "[0, 4096]"
_CPUS_WHY = "a reservation: 0 lets the planner choose; no node has more cores than 4096"
_GPUS_WHY = "a share of GPUs per actor: -1 lets the planner choose, 0 is CPU, no node has more than 64"
_SECONDS = "(0, 604800]"
_SECONDS_WHY = "a wait: 0 would fail at once, and a week is longer than any wait worth making"
_NORM = "(0, 1e6]"
_NORM_WHY = "the gradient norm to clip at: 0 or less would zero or flip the step"


# --------------------------------------------------------------------------- sections


@dataclass
class AtariSettings:
    """EnvPool Atari wrappers (paper Table III). Names are EnvPool's own keyword names."""

    max_episode_steps: int = key(27000, "An episode is cut after this many agent steps (27,000 = 108,000 frames).",
                                 "[1, 1000000]", why="EnvPool's step limit; beyond a million steps a game never ends")
    img_height: int = key(84, "Observation height in pixels after resizing the 210x160 screen.", "[1, 512]",
                          why="the screen is 210 pixels high; beyond 512 is only memory")
    img_width: int = key(84, "Observation width in pixels after resizing the 210x160 screen.", "[1, 512]",
                         why="the screen is 160 pixels wide; beyond 512 is only memory")
    stack_num: int = key(4, "Frames stacked into one observation.", "[1, 64]",
                         why="each frame is another copy of the screen in every state shipped")
    gray_scale: bool = key(True, "Grey-scale frames (one channel) instead of RGB (three).")
    frame_skip: int = key(4, "Emulator frames per agent step (the action repeats; max-pooled over the last two).",
                          "[1, 64]", why="at least one frame a step; beyond 64 the agent barely acts")
    noop_max: int = key(30, "At reset, a random number of no-op actions in [0, noop_max) is played.", "[1, 1000]",
                        why="EnvPool draws from [0, noop_max - 1], so 1 means none; 0 is not a range")
    episodic_life: bool = key(True, "A lost life ends the episode for learning (training only).")
    zero_discount_on_life_loss: bool = key(False, "A lost life zeroes the discount without ending the episode.")
    reward_clip: bool = key(True, "Rewards clipped to their sign (training only).")
    repeat_action_probability: float = key(0.0, "Sticky actions: the previous action repeats with this probability.",
                                           "[0, 1]", why=_PROB_WHY)
    use_inter_area_resize: bool = key(True, "Resize with OpenCV's INTER_AREA (else bilinear).")
    use_fire_reset: bool = key(True, "Press FIRE after a reset in games that need it to start.")
    full_action_space: bool = key(True, "All 18 actions in every game (one action head for all games).")


def _atari_eval() -> AtariSettings:
    return AtariSettings(episodic_life=False, reward_clip=False)


@dataclass
class MinAtarSettings:
    """MinAtar (Young & Tian 2019). Observations are padded to ``channels`` channels."""

    sticky_action_prob: float = key(0.1, "Training: the previous action repeats with this probability.",
                                    "[0, 1]", why=_PROB_WHY)
    difficulty_ramping: bool = key(True, "Games speed up as the episode goes on (MinAtar's default).")
    max_episode_steps: int = key(10000, "An episode is cut after this many steps.", "[1, 1000000]",
                                 why="beyond a million steps a game never ends")
    channels: int = key(10, "Observations are padded with zero channels to this many (10: Seaquest's, the most).",
                        "[1, 64]", why="a game with more channels than this is refused when its env starts; "
                        "beyond 64 the padding is only memory")


@dataclass
class EnvsConfig:
    num_envs: int = key(128, "Training envs per game (Table III).", f"[1, {seeding.MAX_TRAIN_ENVS}]",
                        why="training env seeds of one game are laid out in a stride of 1000, byot_ray/seeding.py")
    eval_num_envs: int = key(32, "Evaluation envs per game (Table III).", f"[1, {seeding.MAX_ENVS}]",
                             why="evaluation env seeds are laid out in disjoint ranges, byot_ray/seeding.py")
    atari_train: AtariSettings = section(AtariSettings, "Atari wrappers for training (Table III, training column).")
    atari_eval: AtariSettings = section(_atari_eval, "Atari wrappers for evaluation (Table III, evaluation column).")
    minatar: MinAtarSettings = section(MinAtarSettings, "MinAtar settings.")
    minatar_eval_sticky_action_prob: float = key(0.1, "Evaluation: MinAtar's sticky-action probability.",
                                                 "[0, 1]", why=_PROB_WHY)


@dataclass
class ModelConfig:
    """Actor-critic network. ``kind``: see ``byot_ray.learning.models``."""

    kind: Literal["auto", "nature_cnn", "resnet", "shared_decoder", "minatar_cnn", "minatar_mlp",
                  "minatar_resnet", "minatar_shared_decoder"] = key(
        "auto", "The network (byot_ray.learning.models); auto: nature_cnn for Atari, minatar_cnn for MinAtar.")
    game_conditioning: bool = key(False, "A one-hot game id concatenated after the encoder.")
    precision: Literal["fp32", "bf16"] = key(
        "fp32", "The learners' forward/backward (PPO updates, distillation steps): fp32, or bf16 autocast "
        "(2-3x faster updates where the CPU has AMX / AVX512-BF16 or on a GPU; weights, optimiser, losses, "
        "acting and relabelling stay float32). Changes results.")
    fused_adam: bool = key(
        False, "The learners' Adam as one fused kernel per step (torch's fused=True): the same update rule, "
        "rounded differently (not bit-identical to the default). Changes results.")
    compile: bool = key(
        False, "torch.compile the learners' forward/backward (PPO updates, distillation steps; acting, "
        "relabelling and measures stay eager), after a one-off compile per process. Needs a C++ compiler on "
        "CPU. Changes results (other rounding). With fused_adam, measured on 2 CPU cores (README, \"Faster "
        "kernels\"): a 1-game Atari iteration 1.30x faster, but a MinAtar-5 one 0.87x.")


@dataclass
class PPOConfig:
    horizon: int = key(128, "Steps each env plays per rollout (one PPO update's batch is num_envs x horizon).",
                       "[1, 4096]", why="a rollout is held in memory whole: 4096 steps x 128 envs of stacked Atari states is 15 GB")
    epochs: int = key(4, "Passes over a rollout per PPO update.", "[1, 1000]",
                      why="beyond a thousand passes the policy only overfits its rollout")
    minibatches: int = key(4, "Minibatches per epoch; must divide num_envs x horizon.", "[1, 4096]",
                           why="at least one; beyond 4096 a minibatch of the paper's 16,384-step rollout is a few steps")
    clip: float = key(0.1, "PPO's clipping range epsilon of the probability ratio.", "(0, 1]",
                      why="0 never moves the policy; above 1 a ratio clipped below 0 means nothing")
    ent_coef: float = key(0.01, "Weight of the entropy bonus.", "[0, 100]",
                          why="a weight: negative rewards certainty, beyond 100 only the entropy counts")
    vf_coef: float = key(0.5, "Weight of the value loss.", "[0, 100]",
                         why="a weight: negative ascends the value error, beyond 100 only the value counts")
    gamma: float = key(0.99, "Discount factor.", "[0, 1]", why="a discount above 1 makes returns diverge")
    gae_lambda: float = key(0.95, "GAE's lambda.", "[0, 1]", why="an interpolation between TD(0) and Monte Carlo")
    norm_adv: bool = key(True, "Normalise advantages per minibatch.")
    clip_vloss: bool = key(False, "Clip the value loss like the policy ratio.")
    target_kl: float | None = key(None, "Stop an update's epochs early once the approximate KL exceeds this.",
                                  "(0, 100]", null="no early stop",
                                  why="a KL of 0 stops at once; beyond 100 it never stops")


@dataclass
class FinetuneConfig:
    """The PPO optimisation of every PPO learner: BYOT's and the centroid's teachers, the
    single-game experts (``ppo_experts``) and the shared network of ``multitask_ppo`` /
    ``pcgrad``. One section on purpose: the baselines are compared with BYOT at the same
    optimiser, and ``updates`` (N_F) is every algorithm's iteration length in PPO updates,
    so all of them evaluate and checkpoint at the same env-step marks.
    ``buffer_rollouts`` is the final batch's size (BYOT, offline); ``keep_optimizer_state``
    applies only where teachers are spawned (byot, centroid) and is refused elsewhere."""

    updates: int = key(100, "N_F: PPO updates per iteration (a BYOT fine-tuning phase).", "[1, 1000000]",
                       why="at least one update an iteration; a million is beyond any budget")
    lr: float = key(2.5e-4, "Adam's learning rate of the PPO learners.", _RATE, why=_RATE_WHY)
    adam_eps: float = key(1e-5, "Adam's epsilon of the PPO learners.", _RATE, why=_EPS_WHY)
    max_grad_norm: float = key(0.5, "The PPO learners' gradients are clipped to this norm.", _NORM, why=_NORM_WHY)
    buffer_rollouts: int = key(1, "Rollouts of the phase kept as the final batch B_i (at most finetune.updates "
                               "where teachers train).", "[1, 1024]",
                               why="the final batch is held and shipped whole: 1024 rollouts of MinAtar is 17 GB a game")
    multigame_clip: Literal["per_game", "sum"] = key(
        "per_game", "multitask_ppo / pcgrad: per_game clips each game's gradient at max_grad_norm and averages "
        "them, so a game's step does not shrink as games are added; sum clips the norm of the summed gradient.")
    keep_optimizer_state: bool = key(False, "Teachers keep their Adam state across spawns (the paper: fresh Adam "
                                     "at every spawn).")


@dataclass
class DistillConfig:
    """N_D, the paper's "distillation steps 100, minibatches 64", read one of two ways:
    ``steps`` gradient steps in all (each on one of the ``minibatches`` game-balanced
    minibatches of B), or ``epochs`` passes over all of them (``epochs x minibatches``
    steps). Set one, the other null. ``stop_kl``: also stop early, at the end of a pass
    over B, once the KL to every teacher is below it (the steps are then a cap)."""

    steps: int | None = key(100, "N_D as gradient steps in all.", "[1, 1000000]", null="N_D read as epochs",
                            why="at least one step; a million is beyond any budget")
    epochs: int | None = key(None, "N_D as passes over the minibatches of B.", "[1, 100000]", null="N_D read as steps",
                             why="at least one pass; beyond 100,000 a distillation never ends")
    minibatches: int = key(64, "B is split into this many game-balanced minibatches.", "[1, 65536]",
                           why="at least one; more than 65,536 leaves minibatches of a few states")
    stop_kl: float | None = key(None, "Stop once the max over games of KL(teacher || student) is below this.",
                                "(0, 100]", null="no early stop", why="a KL is >= 0, so 0 never stops")
    temperature: float = key(1.0, "tau of the policy target softmax(teacher logits / tau); 1: the paper's KL, "
                             "< 1 sharpens it (Rusu et al. 2016).", "(0, 100]",
                             why="0 divides by zero; beyond 100 the target is uniform")
    lr: float = key(5e-4, "The student's Adam learning rate.", _RATE, why=_RATE_WHY)
    anneal_lr: bool = key(False, "Decay the student's learning rate linearly from lr towards 0 over the run's "
                          "budget (iteration i of n at lr x (1 - (i - 1) / n)); off: the paper's constant lr.")
    adam_eps: float = key(1e-5, "The student's Adam epsilon.", _RATE, why=_EPS_WHY)
    max_grad_norm: float | None = key(None, "The student's gradients are clipped to this norm.", _NORM,
                                      null="no clipping", why=_NORM_WHY)
    value_coef: float = key(1.0, "Weight of the value distillation loss.", "[0, 100]",
                            why="a weight: negative ascends the value error, beyond 100 only the value counts")
    loader: Literal["arrow", "ray_data"] = key("arrow", "How final batches reach the distiller: Arrow tables "
                                               "through the object store, or Ray Data.")
    ship_compression: Literal["none", "lz4", "zstd"] = key(
        "none", "Final batches as compressed Arrow IPC (for slow links between nodes); arrow loader only.")


@dataclass
class OfflinePDConfig:
    """``algo=offline_pd``: where B comes from. ``dataset``: a folder written by ``python -m
    byot_ray.dataset collect``, streamed through Ray Data; null: live experts named by
    ``expert_checkpoints`` play and label their games. Each iteration distils one B_i of
    ``finetune.buffer_rollouts`` x ``ppo.horizon`` x ``envs.num_envs`` transitions per game
    (from a dataset: that many rounded up to whole rows, read in a seeded order;
    ``env_steps_per_game`` then counts the transitions read, several passes if the
    dataset is smaller)."""

    dataset: str | None = key(None, "A dataset folder of python -m byot_ray.dataset collect; null: live experts "
                              "(expert_checkpoints).", allowed="null or a folder path")
    rows_per_read: int = key(512, "Dataset rows (one env's ppo.horizon steps each: ~135 KB on MinAtar, ~1 MB on "
                             "Atari) a reader holds at a time: one Ray Data read, shuffled in memory.",
                             "[1, 65536]", why="at least one row; 65,536 Atari rows are 64 GB in memory")
    prefetch: bool = key(False, "Read the next rows_per_read in the background while the current ones are served "
                         "(two reads in memory); changes no row read, only when it is read.")
    student_driven: float = key(0.0, "Live experts only: the share of each game's envs the student plays (the "
                                "expert labels every state either way); 0: the paper's offline PD.", "[0, 1]",
                                why="a share of the envs")


@dataclass
class EvalConfig:
    """Paper Appendix B: ``episodes`` whole games per title, split evenly over
    ``envs.eval_num_envs`` envs, each capped only by the env's own episode limit
    (``byot_ray.learning.evaluation``). There is no step bound: no partial game is ever counted."""

    every_iterations: int = key(1, "Evaluate after every this many iterations (and always after the last).",
                                "[1, 1000000]", why="at least every iteration; a million is beyond any run")
    episodes: int = key(256, "Whole games played per game and evaluation (paper Appendix B).", "[1, 100000]",
                        why="at least one game; 100,000 MinAtar games take hours per evaluation")
    greedy: bool = key(True, "Evaluate the greedy policy (else sample actions).")
    overlap: bool = key(True, "Evaluate while the next fine-tuning phase runs.")
    spread: bool = key(True, "An evaluation the loop waits for plays each game on its own idle per-game actor.")


@dataclass
class CheckpointConfig:
    every_iterations: int = key(1, "Checkpoint after every this many iterations (and always after the last).",
                                "[1, 1000000]", why="at least every iteration; a million is beyond any run")
    resume: bool | Literal["force"] = key(
        True, "Continue the last unfinished run of the same name, refusing one whose config differs in a key "
        "that changes results; force: continue it anyway.", allowed="true, false or 'force'")


@dataclass
class RuntimeConfig:
    """How actors are placed. 0 / ``auto`` values are planned from the cluster."""

    ray_address: str | None = key(None, "The Ray cluster to join; null: $RAY_ADDRESS, else a local Ray.",
                                  allowed="null, auto, host:port or ray://host:port")
    num_cpus: int | None = key(None, "CPUs of a local Ray.", "[1, 4096]", null="all cores",
                               why="at least one core; no machine has more than 4096")
    teacher_cpus: float = key(0.0, "CPUs reserved per teacher (per-game) actor; 0: planned.", _CPUS, why=_CPUS_WHY)
    distiller_cpus: float = key(0.0, "CPUs reserved for the distiller; 0: planned.", _CPUS, why=_CPUS_WHY)
    distiller_gpus: float = key(-1.0, "GPUs of the distiller; -1: planned (a GPU, or a share of the only one); "
                                "0: CPU.", "[0, 64]", special={-1: "planned"}, why=_GPUS_WHY)
    teacher_gpus: float = key(-1.0, "GPUs per teacher; -1: planned (the share the distiller leaves); 0: CPU.",
                              "[0, 64]", special={-1: "planned"}, why=_GPUS_WHY)
    evaluator_cpus: float = key(0.0, "CPUs reserved for the evaluator; 0: planned.", _CPUS, why=_CPUS_WHY)
    torch_threads: int = key(0, "Torch threads per actor; 0: one per reserved CPU.", "[0, 4096]",
                             why="0 follows the reservation; more threads than cores only contend")
    placement_timeout_s: float = key(60.0, "How long to wait for the placement group before failing.",
                                     _SECONDS, why=_SECONDS_WHY)
    connect_timeout_s: float = key(30.0, "An unreachable Ray or MLflow address fails within this.",
                                   _SECONDS, why=_SECONDS_WHY)
    node_wait_s: float = key(600.0, "A lost node's actors not placed again within this: the run stops "
                             "(checkpointed; the same command resumes it).", _SECONDS, why=_SECONDS_WHY)
    phase_timeout_s: float = key(86400.0, "A phase's per-game calls (a fine-tuning or collection phase) not all "
                                 "answered within this while the placement group is whole: the run stops naming "
                                 "the actors it waited for (checkpointed; the same command resumes it).",
                                 "(0, 2592000]", why="a hung call (e.g. a read that never ends) must end the run; "
                                 "a day is far beyond any phase, 30 days the most a run could want")
    dashboard_host: str = key("127.0.0.1", "The interface a local Ray's dashboard listens on (a warning is "
                              "printed when it is not loopback).", allowed="a host name or IP address")
    include_dashboard: bool = key(False, "Start the dashboard with a local Ray.")


@dataclass
class MLflowConfig:
    tracking_uri: str | None = key(None, "The MLflow store; null: $MLFLOW_TRACKING_URI, else "
                                   "sqlite:///mlruns/mlflow.db. Credentials in it are redacted everywhere.",
                                   allowed="null or an MLflow tracking URI")
    experiment: str = key("byot_ray", "The MLflow experiment's name.", allowed="any string")
    run_name: str | None = key(None, "The run's name; null: <config file>-<algo>-seed<seed>.",
                               allowed="null or a plain name (no / or \\; it becomes a folder)")
    report: bool = key(True, "At the end of a run, write its report (per-game table and figures) into <run "
                       "folder>/report and log it as the run's report/ artifacts.")


@dataclass
class TeachersConfig:
    """What a teacher source (``expert_checkpoints``, ``--expert``) may be."""

    allow_code: bool = key(False, "Allow the teacher sources that run code: rllib:<dir> (RLlib unpickles its "
                           "checkpoint) and python:<module>:<attr> (imports a module). Off: only byot_ray "
                           "checkpoints, which load as plain tensors.")


@dataclass
class Config:
    algo: str = key("byot", "The algorithm: a name in byot_ray.algorithms.ALGORITHMS.",
                    allowed="byot, centroid, ppo_experts, multitask_ppo, pcgrad, offline or offline_pd")
    suite: str = key("minatar5", "The games: a suite of byot_ray.envs.suites.", allowed="a suite name")
    games: list[str] = key(factory=list, doc="Games to play; overrides suite when non-empty.",
                           allowed="a list of distinct game names, at most 128")
    seed: int = key(0, "The run's seed.", f"[0, {seeding.MAX_SEED}]",
                    why="environment seeds are laid out in disjoint ranges per run seed, byot_ray/seeding.py")
    env_steps_per_game: int = key(200_000_000, "The budget: env steps per game (one step = one step in each game).",
                                  _STEPS, why=_STEPS_WHY)
    max_iterations: int | None = key(None, "An extra bound on iterations.", _STEPS, null="no bound", why=_STEPS_WHY)
    envs: EnvsConfig = section(EnvsConfig, "Environments.")
    model: ModelConfig = section(ModelConfig, "The network.")
    ppo: PPOConfig = section(PPOConfig, "PPO (paper Table I).")
    finetune: FinetuneConfig = section(FinetuneConfig, "The PPO learners' optimisation.")
    distill: DistillConfig = section(DistillConfig, "Distillation into the student.")
    eval: EvalConfig = section(EvalConfig, "Evaluation.")
    checkpoint: CheckpointConfig = section(CheckpointConfig, "Checkpoints and resume.")
    runtime: RuntimeConfig = section(RuntimeConfig, "Ray and the resource plan.")
    mlflow: MLflowConfig = section(MLflowConfig, "MLflow tracking.")
    offline_pd: OfflinePDConfig = section(OfflinePDConfig, "Offline policy distillation's data.")
    teachers: TeachersConfig = section(TeachersConfig, "What teacher sources may be.")
    expert_checkpoints: dict[str, str] = key(
        factory=dict, doc="offline, offline_pd: game -> its expert, a teacher source of byot_ray.learning.teachers (a .pt "
        "of algo=ppo_experts; rllib:<RLModule dir> and python:<module>:<attr> need teachers.allow_code).",
        allowed="a mapping of game name to teacher source")
    output_dir: str = key("runs", "Run folders go to <output_dir>/<run name>/<stamp>/: checkpoints, results.",
                          allowed="a folder path")

    def validate(self) -> "Config":
        _check_ranges(self)
        return self


# --------------------------------------------------------------------------- the reference


@dataclass(frozen=True)
class KeySpec:
    """One leaf key as the configuration reference shows it."""

    key: str  # dotted key, e.g. "ppo.clip"
    type: str  # human type name, e.g. "float", "int or null", "one of 'a', 'b'"
    default: Any  # the code default (from Config())
    allowed: str  # the accepted range or values in words
    doc: str  # what the key does
    why: str  # why the bound is what it is ("" if there is no bound)


def _leaves(cls: type, prefix: str = ""):
    """``(dotted key, dataclass field, annotation)`` of every leaf key, in declaration order."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        k = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _leaves(hints[f.name], k + ".")
        else:
            yield k, f, hints[f.name]


_SHORT_NAMES = {int: "int", float: "float", bool: "bool", str: "string"}


def _allowed(f: dataclasses.Field, tp: Any) -> str:
    if f.metadata.get("bound") is not None:
        return f.metadata["bound"].text()
    if f.metadata.get("allowed"):
        return f.metadata["allowed"]
    if tp is bool:
        return "true or false"
    return _type_name(tp)


def key_reference() -> list[KeySpec]:
    """Every leaf key of :class:`Config`, in declaration order, with its default (from
    ``Config()``), accepted values, documentation and the reason for its bound."""
    defaults = Config()
    return [KeySpec(key=k, type=_type_name(tp, _SHORT_NAMES), default=get_dotted(defaults, k),
                    allowed=_allowed(f, tp), doc=f.metadata.get("doc", ""), why=f.metadata.get("why", ""))
            for k, f, tp in _leaves(Config)]


# --------------------------------------------------------------------------- checks


def _check_bounds(cfg: Config) -> None:
    """Each numeric key inside its declared :class:`Bound` (``key(..., limits)``)."""
    for k, f, _ in _leaves(Config):
        b = f.metadata.get("bound")
        value = get_dotted(cfg, k)
        if b is not None and not b.admits(value):
            why = f" ({f.metadata['why']})" if f.metadata.get("why") else ""
            raise ConfigError(f"{k}: expected {b.text()}{why}, got {value!r}")


#: Teacher sources that run code when loaded: RLlib unpickles its checkpoint, ``python:``
#: imports a module. Refused unless ``teachers.allow_code`` (``byot_ray.learning.teachers``).
CODE_SOURCES = ("rllib:", "python:")


def code_source_refusal(where: str, source: str) -> str | None:
    """Why the teacher ``source`` named at ``where`` is refused without ``teachers.allow_code``
    (None when it loads as data)."""
    if not source.startswith(CODE_SOURCES):
        return None
    how = "RLlib unpickles its checkpoint" if source.startswith("rllib:") else "it imports that module"
    return (f"{where}: {source!r} runs code when loaded ({how}): a shared config or expert folder could run "
            "anything as you. Load it only from someone you trust, by setting teachers.allow_code=true "
            "(python -m byot_ray.dataset collect: --allow-code); byot_ray checkpoints (.pt) load as plain "
            "tensors and need no permission")


def _check_distill_budget(d: DistillConfig) -> None:
    if (d.steps is None) == (d.epochs is None):
        raise ConfigError(f"distill.steps / distill.epochs: set exactly one (the other null), got "
                          f"steps={d.steps!r}, epochs={d.epochs!r}")


def get_dotted(cfg: Any, key: str) -> Any:
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def _float_values(node: Any, prefix: str = ""):
    """Every float in the config tree, with its dotted key (NaN and inf pass ``<``/``>`` checks)."""
    for f in dataclasses.fields(node):
        key, value = f"{prefix}{f.name}", getattr(node, f.name)
        if dataclasses.is_dataclass(value):
            yield from _float_values(value, key + ".")
        elif isinstance(value, float):
            yield key, value


def _check_ranges(cfg: Config) -> None:
    if cfg.algo in algorithms.REMOVED:
        raise ConfigError(f"algo: {algorithms.REMOVED[cfg.algo]}")
    if cfg.algo not in algorithms.ALGORITHMS:
        raise ConfigError(f"algo: expected one of {', '.join(map(repr, algorithms.ALGORITHMS))}, "
                          f"got {cfg.algo!r}")
    for key, value in _float_values(cfg):
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
    _check_bounds(cfg)
    _check_distill_budget(cfg.distill)
    for game, source in cfg.expert_checkpoints.items():
        refusal = code_source_refusal(f"expert_checkpoints.{game}", source)
        if refusal and not cfg.teachers.allow_code:
            raise ConfigError(refusal)
    if len(cfg.games) > seeding.MAX_GAMES:
        raise ConfigError(f"games: at most {seeding.MAX_GAMES} games, got {len(cfg.games)}")
    repeated = sorted({g for g in cfg.games if cfg.games.count(g) > 1})
    if repeated:
        raise ConfigError(f"games: each game once, got {repeated} more than once")
    name = cfg.mlflow.run_name
    if name is not None and (not name.strip() or name in (".", "..") or any(c in name for c in "/\\\0")):
        raise ConfigError(f"mlflow.run_name: expected a plain name (it becomes a folder under output_dir), "
                          f"got {name!r}")
    batch = cfg.envs.num_envs * cfg.ppo.horizon
    if batch % cfg.ppo.minibatches:
        raise ConfigError(
            f"ppo.minibatches: envs.num_envs x ppo.horizon = {batch} is not divisible by "
            f"{cfg.ppo.minibatches}")
    if cfg.distill.ship_compression != "none" and cfg.distill.loader != "arrow":
        raise ConfigError("distill.ship_compression: compressed final batches need "
                          f"distill.loader=arrow, got loader={cfg.distill.loader!r}")
    for key in ("episodic_life", "reward_clip"):
        if getattr(cfg.envs.atari_eval, key):
            raise ConfigError(f"envs.atari_eval.{key}: evaluation reports whole-game, unclipped "
                              "scores (paper Table III), so it must be false")
    algorithms.check_config(cfg)  # what only this algorithm can honour


# --------------------------------------------------------------------------- building


_PHRASES = {int: "an integer", float: "a number", bool: "true/false", str: "a string"}


def _type_name(tp: Any, names: dict = _PHRASES) -> str:
    """``tp`` in words: ``names`` says the scalars (phrases for messages, short names for the reference)."""
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a, names) for a in get_args(tp))
    if origin is list:
        return f"a list of {_type_name(get_args(tp)[0], names)}"
    if origin is dict:
        k, v = get_args(tp)
        return f"a mapping of {_type_name(k, names)} to {_type_name(v, names)}"
    if tp is type(None):
        return "null"
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def _coerce(value: Any, tp: Any, key: str, default: Any = None) -> Any:
    """Check ``value`` against the annotation ``tp``; ints are accepted where floats are."""
    origin = get_origin(tp)
    bad = ConfigError(f"{key}: expected {_type_name(tp)}, got {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping of the section's keys, got {value!r}")
        return _build(tp, value, key, default)
    if origin is Literal:
        if value not in get_args(tp):
            raise bad
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in get_args(tp):
            if arg is type(None):
                if value is None:
                    return None
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError:
                pass
        raise bad
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise bad
        return [_coerce(v, get_args(tp)[0], f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise bad
        kt, vt = get_args(tp)
        return {_coerce(k, kt, key): _coerce(v, vt, f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp in (int, float) and isinstance(value, str):
        try:  # YAML 1.1 reads 2e8 and 5e-4 as strings
            value = float(value)
        except ValueError:
            raise bad from None
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    raise bad


REMOVED_KEYS = {
    "eval.max_steps": "evaluation plays whole games, each capped only by the env's own limit "
                      "(envs.minatar.max_episode_steps, envs.atari_eval.max_episode_steps); "
                      "delete the key",
}


def _build(cls: type, data: dict, prefix: str = "", base: Any = None) -> Any:
    """A ``cls`` instance: ``base`` (default: ``cls()``) with the keys of ``data`` replaced."""
    base = cls() if base is None else base
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if key in REMOVED_KEYS:
            raise ConfigError(f"{key}: removed; {REMOVED_KEYS[key]}")
        if k not in names:
            close = difflib.get_close_matches(str(k), names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else f"; valid keys: {', '.join(names)}"
            raise ConfigError(f"{key}: unknown key{hint}")
        kwargs[k] = _coerce(v, hints[k], key, getattr(base, k))
    return dataclasses.replace(base, **kwargs)


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for k, v in update.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and out.get(k):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """``{"ppo": {"clip": 0.1}}`` -> ``{"ppo.clip": 0.1}`` (for MLflow params)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and v:
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """``ppo.clip=0.2`` -> ``("ppo.clip", 0.2)``; the value is read as YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value, e.g. ppo.clip=0.2")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"{key}: value {raw!r} is not valid YAML ({exc})") from None
    return key, value


def _nest(key: str, value: Any) -> dict:
    out: dict = {}
    cur = out
    parts = key.split(".")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value
    return out


def _read_mapping(path: Path, what: str) -> dict:
    """The YAML mapping in ``path`` (``yaml.safe_load``; empty file: {}), refused naming the
    file (``what``: "config file", "config overlay") where it is missing or not a mapping."""
    if not path.is_file():
        raise ConfigError(f"{what} {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what} {str(path)!r} is not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{what} {str(path)!r}: expected a mapping at the top level")
    return data


def read_yaml(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    path = Path(path)
    if path.resolve() in _seen:
        chain = " -> ".join(str(p) for p in (*_seen, path.resolve()))
        raise ConfigError(f"config file {str(path)!r}: base: includes itself ({chain})")
    data = _read_mapping(path, "config file")
    base = data.pop("base", None)  # a config may extend another one, relative to itself
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(f"config file {str(path)!r}: base: expected a file name, got {base!r}")
        data = _merge(read_yaml(path.parent / base, (*_seen, path.resolve())), data)
    return data


def read_overlay(path: str | Path) -> dict:
    """An overlay file: a few keys laid over whichever config it is given with (e.g. a
    method variant, ``configs/methods/<name>.yaml``). It names no ``base:``, so that it
    changes the same keys over any config and nothing else."""
    path = Path(path)
    data = _read_mapping(path, "config overlay")
    if "base" in data:
        raise ConfigError(f"config overlay {str(path)!r}: an overlay cannot name a base: (it is laid over "
                          "the config it is given with); give that config with --config instead")
    try:
        _build(Config, data)  # unknown keys and wrong types, named with the file they are in
    except ConfigError as exc:
        raise ConfigError(f"config overlay {str(path)!r}: {exc}") from None
    return data


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (),
                data: dict | None = None, overlays: list[str | Path] | tuple[str | Path, ...] = ()) -> Config:
    """Defaults <- YAML file <- overlay files (:func:`read_overlay`, in order) <- ``data``
    <- ``key=value`` overrides, then validate."""
    merged: dict = {}
    if path is not None:
        merged = _merge(merged, read_yaml(path))
    for overlay in overlays:
        merged = _merge(merged, read_overlay(overlay))
    if data:
        merged = _merge(merged, data)
    for text in overrides:
        key, value = parse_override(text)
        merged = _merge(merged, _nest(key, value))
    return _build(Config, merged).validate()


def config_from_dict(data: dict) -> Config:
    return _build(Config, data).validate()


#: Keys that name one run, or what it may load, rather than what it computes: left out of
#: ``setting_digest``.
RUN_IDENTITY_KEYS = ("seed", "output_dir", "mlflow", "teachers")
#: Keys added after digests were first stored that only guard a run (when to give up), so
#: that adding them left every stored digest valid: left out of ``setting_digest`` too.
GUARD_KEYS = (("runtime", "phase_timeout_s"),)


def setting_digest(cfg: Config) -> str:
    """Short sha1 of everything a run computes with (every key but ``RUN_IDENTITY_KEYS``):
    the file, its bases, the code's defaults and the overrides, resolved. Two spellings of
    one config (an override equal to the default) share it; a changed default does not."""
    values = dataclasses.asdict(cfg)
    for key in RUN_IDENTITY_KEYS:
        values.pop(key, None)
    for section, key in GUARD_KEYS:
        values[section].pop(key, None)
    return hashlib.sha1(json.dumps(values, sort_keys=True, default=str).encode()).hexdigest()[:12]
