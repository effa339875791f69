"""Which env settings a game is played with: a pure function of the config (paper Table III)."""

from __future__ import annotations

from dataclasses import replace

from byot_ray.config import AtariSettings, Config, MinAtarSettings

from .suites import game_kind


def settings_for(cfg: Config, game: str, train: bool) -> AtariSettings | MinAtarSettings:
    """The env settings a game is played with: training or evaluation (paper Table III)."""
    if game_kind(game) == "atari":
        return cfg.envs.atari_train if train else cfg.envs.atari_eval
    if train:
        return cfg.envs.minatar
    return replace(cfg.envs.minatar, sticky_action_prob=cfg.envs.minatar_eval_sticky_action_prob)
