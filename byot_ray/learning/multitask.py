"""Gradient-space multi-game baselines the paper compares BYOT against.

* ``multitask_ppo``: one shared network, each update steps along the games' per-game
  PPO gradients on that update's rollouts of every game: each clipped on its own, then
  averaged (``finetune.multigame_clip``).
* ``pcgrad``: the same, but each game's gradient is projected onto the normal plane of
  every other game's gradient it conflicts with before they are summed (Yu et al. 2020,
  "Gradient Surgery for Multi-Task Learning", Alg. 1). The paper's re-implementation
  used A2C; ours uses the same PPO objective as BYOT's teachers so only the multi-game
  mechanism differs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn

from byot_ray.config import FinetuneConfig, PPOConfig
from byot_ray.learning.models import learner_autocast, learner_module, make_adam
from byot_ray.learning.ppo import ppo_loss

# --------------------------------------------------------------------------- pure functions


def pcgrad_combine(grads: list[torch.Tensor], generator: torch.Generator | None = None,
                   eps: float = 1e-12) -> torch.Tensor:
    """PCGrad on flat per-task gradients: for each task i and each other task j in a random
    order, if ``g_i . g_j < 0`` remove from ``g_i`` its component along ``g_j`` (the
    original ``g_j``); return the sum of the projected gradients."""
    out = torch.zeros_like(grads[0])
    for i, g in enumerate(grads):
        g = g.clone()
        for j in torch.randperm(len(grads), generator=generator).tolist():
            if j == i:
                continue
            dot = torch.dot(g, grads[j])
            if dot < 0:
                g -= dot / (grads[j].dot(grads[j]) + eps) * grads[j]
        out += g
    return out


def clip_norm(grad: torch.Tensor, max_norm: float) -> torch.Tensor:
    """``grad`` scaled to norm ``max_norm`` if longer (``clip_grad_norm_``'s rule, flat)."""
    norm = grad.norm()
    return grad * (max_norm / (norm + 1e-6)).clamp(max=1.0)


def combine_game_gradients(grads: list[torch.Tensor], method: str, clip: str, max_norm: float,
                           generator: torch.Generator | None = None) -> torch.Tensor:
    """One step's gradient from the games' flat gradients.

    ``clip="per_game"``: each game's gradient is clipped to ``max_norm`` on its own, then
    the games are averaged (PCGrad: projected first), so every game weighs the same in the
    step's direction and the step's norm stays <= ``max_norm`` for any number of games.
    ``clip="sum"``: the games are summed (projected) and the sum's norm is clipped, so a
    game with larger gradients dominates and clipping tightens as games are added.
    """
    if clip == "per_game":
        grads = [clip_norm(g, max_norm) for g in grads]
    combined = pcgrad_combine(grads, generator) if method == "pcgrad" else torch.stack(grads).sum(0)
    if clip == "per_game":
        return combined / len(grads)
    return clip_norm(combined, max_norm)


# --------------------------------------------------------------------------- learner


@dataclass
class GameRollout:
    """One game's rollout of one update, flattened ``[T*N]``, with GAE already applied."""

    game_id: int
    obs: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    valid: torch.Tensor

    def __len__(self) -> int:
        return int(self.obs.shape[0])


class MultiTaskPPOLearner:
    """PPO epochs over all games' rollouts at once; ``method`` is "sum" or "pcgrad"."""

    def __init__(self, model: nn.Module, ppo: PPOConfig, finetune: FinetuneConfig, method: str,
                 device: str | torch.device = "cpu", seed: int = 0, precision: str = "fp32",
                 fused_adam: bool = False, compile: bool = False):
        if method not in ("sum", "pcgrad"):
            raise ValueError(f"method: expected 'sum' or 'pcgrad', got {method!r}")
        self.model = model.to(device)
        self.ppo, self.cfg, self.method = ppo, finetune, method
        self.precision = precision  # model.precision: of the forward/backward only
        self.device = torch.device(device)
        self.optimizer = make_adam(model.parameters(), finetune.lr, finetune.adam_eps, fused_adam)
        self.learner = learner_module(self.model, compile)  # model.compile: what the updates call
        self.generator = torch.Generator().manual_seed(seed)
        self.params = [p for p in model.parameters() if p.requires_grad]

    def _game_loss(self, r: GameRollout, idx: torch.Tensor):
        mb = {k: getattr(r, k)[idx].to(self.device) for k in
              ("obs", "actions", "logprobs", "values", "advantages", "returns", "valid")}
        ids = torch.full((len(idx),), r.game_id, dtype=torch.long, device=self.device)
        with learner_autocast(self.precision, self.device):
            logits, values = self.learner(mb["obs"], ids)
        logits, values = logits.float(), values.float()
        return ppo_loss(logits, values, mb["actions"], mb["logprobs"], mb["values"],
                        mb["advantages"], mb["returns"], mb["valid"], self.ppo)

    def _flat_grad(self, loss: torch.Tensor) -> torch.Tensor:
        g = torch.autograd.grad(loss, self.params, allow_unused=True)
        return torch.cat([(x if x is not None else torch.zeros_like(p)).reshape(-1)
                          for x, p in zip(g, self.params)])

    def _set_grad(self, flat: torch.Tensor) -> None:
        offset = 0
        for p in self.params:
            n = p.numel()
            p.grad = flat[offset:offset + n].view_as(p).clone()
            offset += n

    def update(self, rollouts: list[GameRollout]) -> dict[str, float]:
        """``epochs`` x ``minibatches`` steps; each step holds a 1/minibatches slice of
        every game's rollout. With ``finetune.multigame_clip=per_game`` (default) each
        game's gradient is clipped at ``max_grad_norm`` on its own and the step follows the
        games' mean (PCGrad: of the projected gradients), so a game's step is bounded as in
        single-game PPO whatever the number of games; with ``sum``, the summed gradient's
        norm is clipped."""
        stats: dict[str, list[float]] = {}
        conflicts = []
        per_epoch = self.ppo.minibatches * len(rollouts)  # approx_kl values one epoch adds
        for _ in range(self.ppo.epochs):
            perms = [torch.randperm(len(r), generator=self.generator) for r in rollouts]
            for j in range(self.ppo.minibatches):
                per_game = []
                for r, perm in zip(rollouts, perms):
                    m = len(r) // self.ppo.minibatches
                    loss, info = self._game_loss(r, perm[j * m:(j + 1) * m])
                    per_game.append(loss)
                    for k, v in info.items():
                        stats.setdefault(k, []).append(v)
                self.optimizer.zero_grad(set_to_none=True)
                if self.method == "sum" and self.cfg.multigame_clip == "sum":
                    torch.stack(per_game).sum().backward()  # the old rule: clip the sum's norm
                    nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.max_grad_norm)
                else:
                    flat = [self._flat_grad(loss) for loss in per_game]
                    if self.method == "pcgrad":
                        G = torch.stack(flat)
                        dots = G @ G.T
                        conflicts.append(float((dots < 0).float().sum() / max(1, len(flat) * (len(flat) - 1))))
                    self._set_grad(combine_game_gradients(flat, self.method, self.cfg.multigame_clip,
                                                          self.cfg.max_grad_norm, self.generator))
                self.optimizer.step()
            # early stop as the single-game PPO does: the epoch's mean KL over every game
            if self.ppo.target_kl is not None and np.mean(stats["approx_kl"][-per_epoch:]) > self.ppo.target_kl:
                break
        out = {k: float(np.mean(v)) for k, v in stats.items()}
        if conflicts:
            out["conflict_fraction"] = float(np.mean(conflicts))
        return out
