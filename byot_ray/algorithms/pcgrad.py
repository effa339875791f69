"""PCGrad (Yu et al. 2020): multi-task PPO whose per-game gradients are projected off each
other where they conflict before they are summed (``multitask.pcgrad_combine``)."""

from __future__ import annotations

from byot_ray.algorithms.multitask_ppo import MultiTaskPPO


class PCGrad(MultiTaskPPO):
    name = "pcgrad"
    central_kwargs = {"method": "pcgrad"}
