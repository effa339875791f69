"""Evaluate a policy on one game: greedy actions, true scores (paper Appendix B).

Each of the N envs contributes its first ``ceil(episodes / N)`` episodes, and exactly
``episodes`` are kept: stopping at the first ``episodes`` to finish would favour short
(usually bad) episodes. The evaluation settings have no reward clipping and no episodic
life (Table III), so a step's reward is the game's score and an episode is a whole game.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn

from byot_ray.envs import VecEnv


@torch.no_grad()
def evaluate_policy(model: nn.Module, env: VecEnv, episodes: int, game_id: int = 0,
                    greedy: bool = True, max_steps: int = 27000, seed: int = 0,
                    device: str | torch.device = "cpu") -> np.ndarray:
    """Returns the scores of ``episodes`` whole-game episodes (fewer only if every env hit
    ``max_steps`` first; unfinished episodes are then counted with their partial score)."""
    n = env.num_envs
    quota = math.ceil(episodes / n)
    per_env: list[list[float]] = [[] for _ in range(n)]
    running = np.zeros(n, dtype=np.float64)
    generator = torch.Generator().manual_seed(seed)
    ids = torch.full((n,), game_id, dtype=torch.long, device=device)
    obs = env.reset()
    model.eval()
    for _ in range(max_steps):
        logits, _ = model(torch.from_numpy(obs).to(device), ids)
        if greedy:
            actions = logits.argmax(-1).cpu()
        else:
            actions = torch.multinomial(torch.softmax(logits.float().cpu(), -1), 1,
                                        generator=generator).squeeze(1)
        obs, reward, terminated, truncated = env.step(actions.numpy())
        running += reward
        for i in np.flatnonzero(terminated | truncated):
            if len(per_env[i]) < quota:
                per_env[i].append(float(running[i]))
            running[i] = 0.0
        if all(len(s) >= quota for s in per_env):
            break
    else:  # step bound reached: count unfinished episodes with their partial score
        for i in range(n):
            if len(per_env[i]) < quota:
                per_env[i].append(float(running[i]))
    # keep exactly `episodes`, taking each env's episodes round-robin
    scores = [per_env[i][k] for k in range(quota) for i in range(n) if k < len(per_env[i])]
    return np.asarray(scores[:episodes], dtype=np.float64)
