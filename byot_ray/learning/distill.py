"""Multi-game policy distillation: phase 2 of BYOT (paper Sec. IV-B).

    L(theta_hat) = mean_i E_{s ~ B_i} [ KL(sg(pi_theta_i(s)) || pi_hat(s))
                                        + (V_hat(s) - sg(V_theta_i(s)))^2 ]

Each game is weighted equally whatever its reward scale; teachers contribute only
states, logits and values, so the student never sees a reward here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from byot_ray.config import DistillConfig
from byot_ray.learning.models import learner_autocast, learner_module, make_adam

# --------------------------------------------------------------------------- pure functions


def kl_teacher_student(teacher_logits: torch.Tensor, student_logits: torch.Tensor,
                       temperature: float = 1.0) -> torch.Tensor:
    """Per-sample KL(pi_teacher || pi_student) from logits; the teacher side is detached.
    ``temperature`` tau < 1 sharpens the target to softmax(teacher_logits / tau) (Rusu et
    al. 2016): the student then learns the teacher's ranking of actions with a margin, which
    is what greedy evaluation plays. tau = 1 is the paper's loss, computed unchanged."""
    t = teacher_logits.detach().float()
    t_logp = F.log_softmax(t if temperature == 1.0 else t / temperature, dim=-1)
    s_logp = F.log_softmax(student_logits.float(), dim=-1)
    return (t_logp.exp() * (t_logp - s_logp)).sum(-1)


def distill_loss(student_logits: torch.Tensor, student_values: torch.Tensor,
                 teacher_logits: torch.Tensor, teacher_values: torch.Tensor,
                 game_index: torch.Tensor, num_games: int, value_coef: float = 1.0,
                 temperature: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Game-balanced distillation loss.

    Each term is averaged within a game first, then over the games present in the
    minibatch, so a game's weight does not depend on how many of its samples there are.
    ``game_index`` holds each sample's position in ``range(num_games)``; ``temperature``:
    of the policy target (:func:`kl_teacher_student`). Returns
    ``(loss, kl_per_game [G], value_loss_per_game [G])`` (NaN for absent games).
    """
    kl = kl_teacher_student(teacher_logits, student_logits, temperature)
    v_err = (student_values.float() - teacher_values.detach().float()) ** 2
    counts = torch.bincount(game_index, minlength=num_games).float()
    kl_g = torch.zeros(num_games, device=kl.device).index_add(0, game_index, kl)
    v_g = torch.zeros(num_games, device=kl.device).index_add(0, game_index, v_err)
    present = counts > 0
    kl_g = kl_g / counts.clamp(min=1)
    v_g = v_g / counts.clamp(min=1)
    loss = (kl_g[present] + value_coef * v_g[present]).mean()
    nan = torch.full_like(kl_g, float("nan"))
    return loss, torch.where(present, kl_g, nan).detach(), torch.where(present, v_g, nan).detach()


# --------------------------------------------------------------------------- data


@dataclass
class GameData:
    """One game's share of B: states with the final teacher's logits and values."""

    game: str
    game_id: int  # the id the model's game conditioning uses
    obs: torch.Tensor  # uint8 [M, C, H, W]
    logits: torch.Tensor  # float32 [M, A]
    values: torch.Tensor  # float32 [M]

    def __len__(self) -> int:
        return int(self.obs.shape[0])


class BalancedMinibatches:
    """Splits each game's data into ``minibatches`` shuffled chunks; minibatch j holds
    chunk j of every game, so every gradient step sees all games equally."""

    def __init__(self, data: list[GameData], minibatches: int, generator: torch.Generator):
        if not data:
            raise ValueError("distillation needs at least one game's final batch")
        self.data = data
        self.minibatches = minibatches
        self.generator = generator
        self.per_game = [max(1, len(d) // minibatches) for d in data]
        self._pass: list[torch.Tensor] = []
        self._next = minibatches

    def __iter__(self):
        return self

    def __next__(self) -> tuple[list[torch.Tensor], int]:
        if self._next >= self.minibatches:  # a new pass over B
            self._pass = [torch.randperm(len(d), generator=self.generator) for d in self.data]
            self._next = 0
        j = self._next
        self._next += 1
        idx = []
        for perm, m in zip(self._pass, self.per_game):
            start = (j * m) % max(1, len(perm))
            idx.append(perm[start:start + m])
        return idx, j


def annealed_lr(lr: float, steps_done: int, budget: int) -> float:
    """``distill.anneal_lr``: the learning rate of the iteration that starts after
    ``steps_done`` of ``budget`` env steps per game, linear from ``lr`` (the first) towards
    0 (CleanRL's ``frac = 1 - (iteration - 1) / num_iterations``, counted in env steps)."""
    return lr * max(0.0, 1.0 - steps_done / budget)


# --------------------------------------------------------------------------- distiller


class PolicyDistiller:
    """Runs N_D game-balanced distillation steps on the student; keeps its Adam state
    across iterations (SPEC: student optimizer state kept across calls). N_D is read as
    ``distill.steps`` gradient steps or ``distill.epochs`` passes over B (``DistillConfig``)."""

    def __init__(self, model: nn.Module, cfg: DistillConfig, device: str | torch.device = "cpu",
                 seed: int = 0, precision: str = "fp32", fused_adam: bool = False, compile: bool = False):
        self.model = model.to(device)
        self.cfg = cfg
        self.precision = precision  # model.precision: of the steps' forward/backward; measure() is fp32
        self.device = torch.device(device)
        self.optimizer = make_adam(model.parameters(), cfg.lr, cfg.adam_eps, fused_adam)
        self.learner = learner_module(self.model, compile)  # model.compile: what the steps call
        self.generator = torch.Generator().manual_seed(seed)

    def _minibatch(self, data: list[GameData], idx: list[torch.Tensor]):
        obs = torch.cat([d.obs[i] for d, i in zip(data, idx)]).to(self.device, non_blocking=True)
        logits = torch.cat([d.logits[i] for d, i in zip(data, idx)]).to(self.device)
        values = torch.cat([d.values[i] for d, i in zip(data, idx)]).to(self.device)
        game_index = torch.cat([torch.full((len(i),), g, dtype=torch.long)
                                for g, i in enumerate(idx)]).to(self.device)
        game_ids = torch.cat([torch.full((len(i),), d.game_id, dtype=torch.long)
                              for d, i in zip(data, idx)]).to(self.device)
        return obs, logits, values, game_index, game_ids

    @torch.no_grad()
    def measure(self, data: list[GameData], samples_per_game: int = 2048
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per game, on (up to) ``samples_per_game`` states of each: the KL to the
        distillation target (the teacher's policy at ``distill.temperature``), the value
        error, and how often the student's most likely action is the teacher's (what
        greedy evaluation plays; a small KL can still flip near-ties)."""
        kls, vls, agree = [], [], []
        for d in data:
            n = min(len(d), samples_per_game)
            idx = torch.linspace(0, len(d) - 1, n).long()
            lg, v = self.model(d.obs[idx].to(self.device),
                               torch.full((n,), d.game_id, dtype=torch.long, device=self.device))
            t_logits = d.logits[idx].to(self.device)
            kls.append(kl_teacher_student(t_logits, lg, self.cfg.temperature).mean().item())
            vls.append(((v.float() - d.values[idx].to(self.device)) ** 2).mean().item())
            agree.append((lg.argmax(-1) == t_logits.argmax(-1)).float().mean().item())
        return np.array(kls), np.array(vls), np.array(agree)

    def step_budget(self) -> int:
        """N_D in gradient steps: ``distill.steps``, or ``distill.epochs`` passes over the
        ``distill.minibatches`` minibatches of B."""
        return self.cfg.steps if self.cfg.steps is not None else self.cfg.epochs * self.cfg.minibatches

    def distill(self, data: list[GameData], steps: int | None = None, lr: float | None = None
                ) -> dict[str, object]:
        """Up to N_D gradient steps (``steps`` overrides the config's budget) at learning
        rate ``lr`` (None: the optimizer's, ``distill.lr`` unless changed before); with
        ``distill.stop_kl``, stops at the end of the first pass over B after which the KL
        to every teacher is below it. Returns per-game KL, value loss and greedy agreement
        (:meth:`measure`) before and after."""
        steps = self.step_budget() if steps is None else steps
        if lr is not None:
            for group in self.optimizer.param_groups:
                group["lr"] = lr
        t0 = time.perf_counter()
        kl_before, _, agree_before = self.measure(data)
        t_steps = time.perf_counter()
        batches = BalancedMinibatches(data, self.cfg.minibatches, self.generator)
        samples, done, check_s = 0, 0, 0.0
        kl_after = v_after = agree = None
        self.model.train()  # measure() below does not change the mode
        while done < steps:
            idx, j = next(batches)
            obs, t_logits, t_values, game_index, game_ids = self._minibatch(data, idx)
            with learner_autocast(self.precision, self.device):
                s_logits, s_values = self.learner(obs, game_ids)
            s_logits, s_values = s_logits.float(), s_values.float()
            loss, _, _ = distill_loss(s_logits, s_values, t_logits, t_values, game_index,
                                      len(data), self.cfg.value_coef, self.cfg.temperature)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.cfg.max_grad_norm is not None:
                nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.max_grad_norm)
            self.optimizer.step()
            samples += obs.shape[0]
            done += 1
            if self.cfg.stop_kl is not None and j == self.cfg.minibatches - 1 and done < steps:
                t_check = time.perf_counter()  # end of a pass over B: close enough to every teacher?
                kl_after, v_after, agree = self.measure(data)
                check_s += time.perf_counter() - t_check
                if float(kl_after.max()) < self.cfg.stop_kl:
                    break
                kl_after = None
        step_s = time.perf_counter() - t_steps - check_s
        if kl_after is None:
            kl_after, v_after, agree = self.measure(data)
        total_s = time.perf_counter() - t0
        return {
            "games": [d.game for d in data],
            "kl_before": kl_before, "kl": kl_after, "value_loss": v_after,
            "agree_before": agree_before, "agree": agree,
            "steps": done, "stopped_early": done < steps, "lr": self.optimizer.param_groups[0]["lr"],
            "samples": samples, "distill_s": total_s, "step_s": step_s,
            "measure_s": total_s - step_s, "samples_per_s": samples / max(step_s, 1e-9),
        }
