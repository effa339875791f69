"""Teachers for offline policy distillation: anything that maps observations to
``(logits, values)`` on the game's own action space.

A teacher is called like our network, ``teacher(obs, game_ids=None) -> (logits [B, A],
values [B])`` on uint8 observations ``[B, C, H, W]`` exactly as the game's env gives them,
and says what it expects through ``obs_shape`` and ``num_actions``. Three sources, named by
the value of ``expert_checkpoints.<game>`` (or ``--expert game=SOURCE`` of
``python -m byot_ray.dataset collect``):

* ``path/to/latest.pt``: an expert checkpoint of byot_ray (``algo=ppo_experts`` exports one
  per game to ``<run>/experts/<game>/latest.pt``);
* ``rllib:<dir>``: an RLModule checkpoint, e.g. an expert trained by RLlib's PPO
  (``python -m byot_ray.rllib_expert``), called through its RLModule API. Loading it
  unpickles, so it runs code: only with ``allow_code`` (``teachers.allow_code=true``);
* ``python:<module>:<attr>``: your own code, imported: only with ``allow_code`` too. ``attr`` is called as ``attr(game, spec)``
  (``spec``: the game's ``byot_ray.envs.EnvSpec``) and returns a teacher: an object with
  ``obs_shape``, ``num_actions`` and ``__call__(obs, game_ids=None) -> (logits, values)``
  (torch tensors), or a plain function of that signature, which is then taken to expect
  the game's own shapes.

A teacher whose observation shape or action count differs from the game's is refused with
a message naming both (``check_teacher``).
"""

from __future__ import annotations

import hashlib
import importlib
from pathlib import Path

import torch
import torch.nn as nn

from byot_ray.config import code_source_refusal
from byot_ray.envs import EnvSpec
from byot_ray.learning.checkpoint import CheckpointError, load_checkpoint
from byot_ray.learning.models import build_model


class TeacherError(ValueError):
    """A teacher that cannot be loaded, or does not fit its game."""


class NetworkTeacher(nn.Module):
    """Our own network (an expert checkpoint) as a teacher of one game."""

    def __init__(self, model: nn.Module, game_id: int = 0):
        super().__init__()
        self.model, self.game_id = model, game_id
        self.obs_shape, self.num_actions = tuple(model.obs_shape), int(model.num_actions)

    def forward(self, obs: torch.Tensor, game_ids: torch.Tensor | None = None):
        ids = torch.full((obs.shape[0],), self.game_id, dtype=torch.long, device=obs.device)
        return self.model(obs, ids)


class CallableTeacher(nn.Module):
    """A user's function as a teacher (``python:<module>:<attr>`` returning a function)."""

    def __init__(self, fn, obs_shape: tuple, num_actions: int):
        super().__init__()
        self.fn, self.obs_shape, self.num_actions = fn, tuple(obs_shape), int(num_actions)

    def forward(self, obs: torch.Tensor, game_ids: torch.Tensor | None = None):
        return self.fn(obs, game_ids)


def source_hash(source: str) -> str:
    """sha256 of the teacher's file (a checkpoint, or every file of an RLModule directory);
    for ``python:`` sources, of the name (its code is the user's)."""
    kind, _, rest = source.partition(":") if source.startswith(("rllib:", "python:")) else ("", "", source)
    h = hashlib.sha256()
    if kind == "python":
        h.update(source.encode())
        return h.hexdigest()
    path = Path(rest)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        h.update(str(p.relative_to(path) if path.is_dir() else p.name).encode())
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def load_teacher(source: str, game: str, spec: EnvSpec, model_kind: str = "auto",
                 allow_code: bool = False) -> nn.Module:
    """The teacher named by ``source`` (see the module doc), checked against ``spec``. A
    source that runs code when loaded (``rllib:``, ``python:``) is refused unless ``allow_code``."""
    refusal = code_source_refusal(f"expert_checkpoints.{game}", source)
    if refusal and not allow_code:
        raise TeacherError(refusal)
    if source.startswith("rllib:"):
        from byot_ray.rllib.teacher import RLlibTeacher  # deferred: imports RLlib (an optional dependency)

        try:
            teacher = RLlibTeacher.from_checkpoint(source[len("rllib:"):])
        except TeacherError:
            raise
        except Exception as exc:  # noqa: BLE001 - RLlib's own errors, named for the user
            raise TeacherError(f"expert_checkpoints.{game}: {source!r} is not a loadable RLModule "
                               f"checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from None
    elif source.startswith("python:"):
        teacher = _user_teacher(source, game, spec)
    else:
        teacher = _checkpoint_teacher(source, game, spec, model_kind)
    check_teacher(teacher, game, spec, source)
    return teacher.eval()


def check_teacher(teacher, game: str, spec: EnvSpec, source: str = "the teacher") -> None:
    """Refuse a teacher built for other observations or another action space."""
    want = (tuple(spec.obs_shape), int(spec.num_actions))
    have = (tuple(getattr(teacher, "obs_shape", ())), int(getattr(teacher, "num_actions", -1)))
    if have != want:
        raise TeacherError(
            f"expert_checkpoints.{game}: {source!r} expects observations {have[0]} and {have[1]} actions, "
            f"but {game!r} gives observations {want[0]} and has {want[1]} actions")


def _checkpoint_teacher(path: str, game: str, spec: EnvSpec, model_kind: str) -> nn.Module:
    try:
        weights = load_checkpoint(path)["student"]
    except CheckpointError as exc:
        raise TeacherError(f"expert_checkpoints.{game}: {exc}") from None
    if not weights:
        raise TeacherError(f"expert_checkpoints.{game}: {path!r} holds no network "
                           "(expected an expert exported by algo=ppo_experts)")
    model = _network_for(weights, spec, model_kind)
    if model is None:
        shapes = {k: tuple(v.shape) for k, v in weights.items() if k.endswith("weight")}
        first, last = next(iter(shapes.items())), list(shapes.items())[-2:]
        raise TeacherError(
            f"expert_checkpoints.{game}: {path!r} is not a {model_kind!r} network for this game (another "
            f"architecture, game conditioning, observations or action space: its first layer {first[0]} {first[1]}, its heads {last}), "
            f"but {game!r} gives observations {tuple(spec.obs_shape)} and has {spec.num_actions} actions")
    return NetworkTeacher(model)


def _network_for(weights: dict, spec: EnvSpec, model_kind: str):
    """Our network of ``model_kind`` for the game's shapes that accepts ``weights``, or
    None. A single-game expert has no game conditioning (``algo=ppo_experts`` default)."""
    model = build_model(model_kind, tuple(spec.obs_shape), spec.num_actions)
    try:
        model.load_state_dict(weights)
    except RuntimeError:
        return None
    return model


def _user_teacher(source: str, game: str, spec: EnvSpec) -> nn.Module:
    try:
        _, module, attr = source.split(":", 2)
        factory = getattr(importlib.import_module(module), attr)
    except (ValueError, ImportError, AttributeError) as exc:
        raise TeacherError(f"expert_checkpoints.{game}: {source!r}: expected python:<module>:<attr> naming "
                           f"an importable callable ({type(exc).__name__}: {exc})") from None
    teacher = factory(game, spec)
    if hasattr(teacher, "obs_shape") and hasattr(teacher, "num_actions"):
        if not isinstance(teacher, nn.Module):
            teacher = CallableTeacher(teacher, teacher.obs_shape, teacher.num_actions)
        return teacher
    if callable(teacher):
        return CallableTeacher(teacher, spec.obs_shape, spec.num_actions)
    raise TeacherError(f"expert_checkpoints.{game}: {source!r} returned {type(teacher).__name__}, "
                       "expected a teacher (obs -> (logits, values))")


__all__ = ["TeacherError", "NetworkTeacher", "CallableTeacher", "load_teacher", "check_teacher",
           "source_hash"]
