"""PPO fine-tuner: phase 1 of BYOT (paper Sec. IV-A, Eq. 2), CleanRL-style.

Everything a PPO update does is in this file: rollout collection, GAE, the clipped
surrogate, value loss, entropy bonus, advantage normalisation and gradient clipping.
``PPOFineTuner.run`` starts from the parameters it was given (the student's, for a
bootstrapped teacher), runs N_F updates on one game and returns the *final batch*:
the last rollouts with the final teacher's logits and values on those states.

Autoreset convention (see ``byot_ray.envs.base``): after a step reports terminated or
truncated, the obs it returned is that episode's final observation and the *next* step
is a reset step whose action is ignored. Reset steps are masked out of the PPO loss
(``valid``); a truncated step bootstraps from the value of its final observation.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from byot_ray.batches.final_batch import FinalBatch
from byot_ray.config import FinetuneConfig, PPOConfig
from byot_ray.envs import VecEnv
from byot_ray.learning.models import learner_autocast, learner_module, make_adam

# --------------------------------------------------------------------------- pure functions


def compute_gae(rewards: torch.Tensor, values: torch.Tensor, last_value: torch.Tensor,
                terminated: torch.Tensor, truncated: torch.Tensor, gamma: float,
                gae_lambda: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a time-major rollout ``[T, N]``.

    ``values[t]`` is V(obs[t]); the value after step t is ``values[t+1]`` (``last_value``
    after the final step). With next-step autoreset the obs following a truncated step
    is that episode's final observation, so truncation bootstraps from it while
    termination does not; both cut the lambda-trace so nothing leaks across episodes.
    Returns ``(advantages, returns)``.
    """
    T = rewards.shape[0]
    next_values = torch.cat([values[1:], last_value.unsqueeze(0)], dim=0)
    not_terminated = 1.0 - terminated.float()
    not_done = 1.0 - (terminated | truncated).float()
    deltas = rewards + gamma * next_values * not_terminated - values
    advantages = torch.zeros_like(rewards)
    last_gae = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        last_gae = deltas[t] + gamma * gae_lambda * not_done[t] * last_gae
        advantages[t] = last_gae
    return advantages, advantages + values


def ppo_loss(logits: torch.Tensor, values: torch.Tensor, actions: torch.Tensor,
             old_logprobs: torch.Tensor, old_values: torch.Tensor, advantages: torch.Tensor,
             returns: torch.Tensor, mask: torch.Tensor, cfg: PPOConfig
             ) -> tuple[torch.Tensor, dict[str, float]]:
    """L = -L^CLIP + c1 L^VF - c2 H over the ``mask``-ed (non-reset) samples of a minibatch."""
    mask = mask.float()
    n = mask.sum().clamp(min=1.0)
    log_probs = F.log_softmax(logits, dim=-1)
    new_logprobs = log_probs.gather(1, actions.unsqueeze(1)).squeeze(1)
    entropy = -(log_probs.exp() * log_probs).sum(-1)
    log_ratio = new_logprobs - old_logprobs
    ratio = log_ratio.exp()
    if cfg.norm_adv:
        mean = (advantages * mask).sum() / n
        std = (((advantages - mean) ** 2 * mask).sum() / (n - 1).clamp(min=1.0)).sqrt()
        advantages = (advantages - mean) / (std + 1e-8)
    pg_loss = torch.max(-advantages * ratio,
                        -advantages * torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip))
    pg_loss = (pg_loss * mask).sum() / n
    if cfg.clip_vloss:
        v_clipped = old_values + torch.clamp(values - old_values, -cfg.clip, cfg.clip)
        v_loss = 0.5 * torch.max((values - returns) ** 2, (v_clipped - returns) ** 2)
    else:
        v_loss = 0.5 * (values - returns) ** 2
    v_loss = (v_loss * mask).sum() / n
    entropy_mean = (entropy * mask).sum() / n
    loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * entropy_mean
    with torch.no_grad():
        approx_kl = (((ratio - 1) - log_ratio) * mask).sum() / n
        clipfrac = (((ratio - 1.0).abs() > cfg.clip).float() * mask).sum() / n
    return loss, {"pg_loss": pg_loss.item(), "v_loss": v_loss.item(),
                  "entropy": entropy_mean.item(), "approx_kl": approx_kl.item(),
                  "clipfrac": clipfrac.item()}


# --------------------------------------------------------------------------- rollouts


@dataclass
class Rollout:
    """One PPO rollout, time-major ``[T, N]``; ``valid`` is False on reset steps."""

    obs: torch.Tensor  # uint8 [T, N, C, H, W]
    actions: torch.Tensor  # int64
    logprobs: torch.Tensor
    values: torch.Tensor
    rewards: torch.Tensor
    terminated: torch.Tensor  # bool
    truncated: torch.Tensor  # bool
    valid: torch.Tensor  # bool
    last_value: torch.Tensor  # [N], V(obs after the last step)


@dataclass
class FinetuneResult:
    final_batch: FinalBatch | None  # None when run(final_batch=False)
    metrics: dict[str, float] = field(default_factory=dict)


class PPOFineTuner:
    """Owns one game's envs and one teacher network; fine-tunes it with PPO.

    Env state persists across phases (a teacher continues its episodes when it is
    re-spawned from new student weights), as a long-lived per-game worker would.
    """

    def __init__(self, model: nn.Module, env: VecEnv, ppo: PPOConfig, finetune: FinetuneConfig,
                 game: str, game_id: int, device: str | torch.device = "cpu", seed: int = 0,
                 precision: str = "fp32", fused_adam: bool = False, compile: bool = False):
        self.model = model.to(device)
        self.precision = precision  # model.precision: of the update's forward/backward only
        self.fused_adam = fused_adam  # model.fused_adam
        self.learner = learner_module(self.model, compile)  # model.compile: what update() calls
        self.env = env
        self.ppo = ppo
        self.cfg = finetune
        self.game = game
        self.game_id = game_id
        self.device = torch.device(device)
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self.optimizer = self._new_optimizer()
        self.next_obs = torch.from_numpy(env.reset())
        self.next_done = torch.zeros(env.num_envs, dtype=torch.bool)  # done at the previous step
        self.env_steps = 0
        self.inference_s = 0.0  # seconds in the policy's forward pass while collecting
        self.recent_returns: deque[float] = deque(maxlen=max(env.num_envs, 16))
        self.game_ids = torch.full((env.num_envs,), game_id, dtype=torch.long, device=self.device)

    def _new_optimizer(self) -> torch.optim.Optimizer:
        return make_adam(self.model.parameters(), self.cfg.lr, self.cfg.adam_eps, self.fused_adam)

    def load_student(self, state_dict: dict[str, torch.Tensor]) -> None:
        """Spawn: theta_i <- theta_hat. A fresh Adam unless finetune.keep_optimizer_state."""
        self.model.load_state_dict(state_dict)
        if not self.cfg.keep_optimizer_state:
            self.optimizer = self._new_optimizer()

    # ----------------------------------------------------------------------- acting

    def _forward(self, obs: torch.Tensor, game_ids: torch.Tensor | None = None, module: nn.Module | None = None):
        obs = obs.to(self.device, non_blocking=True)
        ids = self.game_ids[: obs.shape[0]] if game_ids is None else game_ids
        if ids.shape[0] != obs.shape[0]:
            ids = torch.full((obs.shape[0],), self.game_id, dtype=torch.long, device=self.device)
        return (self.model if module is None else module)(obs, ids)

    @torch.no_grad()
    def collect_rollout(self) -> Rollout:
        T, N = self.ppo.horizon, self.env.num_envs
        obs_buf = torch.empty((T, N, *self.next_obs.shape[1:]), dtype=torch.uint8)
        actions = torch.empty((T, N), dtype=torch.long)
        logprobs = torch.empty((T, N))
        values = torch.empty((T, N))
        rewards = torch.empty((T, N))
        terminated = torch.empty((T, N), dtype=torch.bool)
        truncated = torch.empty((T, N), dtype=torch.bool)
        valid = torch.empty((T, N), dtype=torch.bool)
        clock = time.perf_counter
        for t in range(T):
            obs_buf[t] = self.next_obs
            valid[t] = ~self.next_done
            t0 = clock()
            logits, value = self._forward(self.next_obs)
            logits, value = logits.cpu(), value.cpu()
            self.inference_s += clock() - t0
            log_probs = F.log_softmax(logits, dim=-1)
            action = torch.multinomial(log_probs.exp(), 1, generator=self.generator).squeeze(1)
            actions[t] = action
            logprobs[t] = log_probs.gather(1, action.unsqueeze(1)).squeeze(1)
            values[t] = value
            obs, reward, term, trunc = self.env.step(action.numpy())
            rewards[t] = torch.from_numpy(np.asarray(reward, dtype=np.float32))
            terminated[t] = torch.from_numpy(np.asarray(term, dtype=bool))
            truncated[t] = torch.from_numpy(np.asarray(trunc, dtype=bool))
            self.next_obs = torch.from_numpy(obs)
            self.next_done = terminated[t] | truncated[t]
        self.env_steps += T * N
        for ret, _length in self.env.pop_episodes():
            self.recent_returns.append(float(ret))
        _, last_value = self._forward(self.next_obs)
        return Rollout(obs_buf, actions, logprobs, values, rewards, terminated, truncated,
                       valid, last_value.cpu())

    # ----------------------------------------------------------------------- learning

    def update(self, rollout: Rollout) -> dict[str, float]:
        """One PPO update: GAE, then ``epochs`` x ``minibatches`` clipped-surrogate steps."""
        cfg = self.ppo
        advantages, returns = compute_gae(rollout.rewards, rollout.values, rollout.last_value,
                                          rollout.terminated, rollout.truncated, cfg.gamma,
                                          cfg.gae_lambda)
        obs = rollout.obs.flatten(0, 1)
        flat = {k: v.flatten(0, 1) for k, v in dict(
            actions=rollout.actions, logprobs=rollout.logprobs, values=rollout.values,
            advantages=advantages, returns=returns, valid=rollout.valid).items()}
        batch = obs.shape[0]
        mb_size = batch // cfg.minibatches
        stats: dict[str, list[float]] = {}
        for _epoch in range(cfg.epochs):
            perm = torch.randperm(batch, generator=self.generator)
            for start in range(0, mb_size * cfg.minibatches, mb_size):
                idx = perm[start:start + mb_size]
                with learner_autocast(self.precision, self.device):
                    logits, values = self._forward(obs[idx], module=self.learner)
                logits, values = logits.float(), values.float()
                mb = {k: v[idx].to(self.device) for k, v in flat.items()}
                loss, info = ppo_loss(logits, values, mb["actions"], mb["logprobs"],
                                      mb["values"], mb["advantages"], mb["returns"],
                                      mb["valid"], cfg)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.max_grad_norm)
                self.optimizer.step()
                for k, v in info.items():
                    stats.setdefault(k, []).append(v)
            if cfg.target_kl is not None and np.mean(stats["approx_kl"][-cfg.minibatches:]) > cfg.target_kl:
                break
        return {k: float(np.mean(v)) for k, v in stats.items()}

    @torch.no_grad()
    def teacher_outputs(self, obs: torch.Tensor, chunk: int = 4096) -> tuple[torch.Tensor, torch.Tensor]:
        """The current network's logits and values on ``obs`` ``[M, C, H, W]``."""
        logits, values = [], []
        for start in range(0, obs.shape[0], chunk):
            lg, v = self._forward(obs[start:start + chunk])
            logits.append(lg.float().cpu())
            values.append(v.float().cpu())
        return torch.cat(logits), torch.cat(values)

    def run(self, updates: int | None = None, train: bool = True, final_batch: bool = True) -> FinetuneResult:
        """N_F PPO updates; the final batch holds the last ``buffer_rollouts`` rollouts.

        ``train=False`` collects ``buffer_rollouts`` rollouts without updating (a fixed
        expert that only labels data). ``final_batch=False`` skips relabelling the kept
        rollouts (nothing is shipped: the centroid ablation needs only the weights); the
        result's ``final_batch`` is then None.
        """
        updates = self.cfg.updates if updates is None else updates
        keep = self.cfg.buffer_rollouts
        kept: deque[Rollout] = deque(maxlen=keep)
        t0 = time.perf_counter()
        rollout_s = update_s = 0.0
        stats: dict[str, float] = {}
        steps_before, inference_before = self.env_steps, self.inference_s
        for _ in range(updates if train else keep):
            t = time.perf_counter()
            rollout = self.collect_rollout()
            rollout_s += time.perf_counter() - t
            kept.append(rollout)
            if train:
                t = time.perf_counter()
                stats = self.update(rollout)
                update_s += time.perf_counter() - t
        t = time.perf_counter()
        final = self._final_batch(kept) if final_batch else None
        relabel_s = time.perf_counter() - t
        metrics = {f"ppo/{k}": v for k, v in stats.items()}
        metrics.update({
            "env_steps": float(self.env_steps - steps_before),
            "rollout_s": rollout_s, "inference_s": self.inference_s - inference_before,
            "update_s": update_s, "relabel_s": relabel_s,
            "finetune_s": time.perf_counter() - t0,
        })
        if self.recent_returns:
            metrics["train_return"] = float(np.mean(self.recent_returns))
        return FinetuneResult(final, metrics)

    def _final_batch(self, kept: deque[Rollout]) -> FinalBatch:
        """The kept rollouts labelled with the current network's logits and values."""
        obs = torch.cat([r.obs for r in kept])  # [k*T, N, ...]
        T, N = obs.shape[:2]
        logits, values = self.teacher_outputs(obs.flatten(0, 1))
        return FinalBatch(
            game=self.game, game_id=self.game_id, obs=obs.numpy(),
            actions=torch.cat([r.actions for r in kept]).numpy(),
            rewards=torch.cat([r.rewards for r in kept]).numpy().astype(np.float32),
            terminated=torch.cat([r.terminated for r in kept]).numpy(),
            truncated=torch.cat([r.truncated for r in kept]).numpy(),
            logits=logits.reshape(T, N, -1).numpy(),
            values=values.reshape(T, N).numpy())
