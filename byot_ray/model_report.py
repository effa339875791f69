"""Parameter-count report of the actor-critic variants, against the paper's totals.

The paper gives only parameter totals for its networks, so this table is how the
layouts in ``byot_ray.learning.models`` (and ``docs/models.md``) were checked against it; run
``python -m byot_ray.model_report``.
"""

from __future__ import annotations

import torch

from byot_ray.learning.models import (ATARI_NUM_ACTIONS, ATARI_OBS_SHAPE, KINDS, MINATAR_CHANNELS,
                                      MINATAR_NUM_ACTIONS, MINATAR_OBS_SHAPE, MINATAR_RESNET_BLOCKS,
                                      PAPER_PARAMS, RESNET_BLOCKS, RESNET_CHANNELS, ActorCritic,
                                      count_parameters)

INPUTS = (("atari", ATARI_OBS_SHAPE, ATARI_NUM_ACTIONS, 40, "nature_cnn"),
          ("minatar", MINATAR_OBS_SHAPE, MINATAR_NUM_ACTIONS, 5, "minatar_cnn"))
"""(input, obs_shape, num_actions, games of its suite (Atari-40, MinAtar-5), the kind the
ablations change on that input)."""


def parameter_table(num_games: int | None = None) -> list[dict]:
    """One row per (kind, conditioning, input) the kind accepts, with the paper's figure.

    ``num_games``: the one-hot width of the conditioned rows; None takes each input's suite
    (40 for Atari, 5 for MinAtar). ``x_base`` is the count over the input's base model
    (nature_cnn / minatar_cnn) with the same conditioning: the ablation's relative change.
    """
    with torch.device("meta"):  # shapes only: no memory, no initialisation (seconds for resnet)
        return _rows(num_games)


def _rows(num_games: int | None) -> list[dict]:
    rows = []
    for name, shape, actions, suite_games, base_kind in INPUTS:
        games = suite_games if num_games is None else num_games
        for cond in (False, True):
            base = count_parameters(ActorCritic(base_kind, shape, actions, num_games=games,
                                                game_conditioning=cond))
            for kind in KINDS:
                try:
                    model = ActorCritic(kind, shape, actions, num_games=games,
                                        game_conditioning=cond)
                except ValueError:
                    continue
                n = count_parameters(model)
                paper = PAPER_PARAMS.get(kind) if (name == "atari" and not cond) else None
                rows.append({"kind": kind, "game_conditioning": cond,
                             "num_games": games if cond else 1, "input": name,
                             "obs_shape": shape, "num_actions": actions, "params": n,
                             "x_base": n / base, "paper": paper,
                             "diff_pct": None if paper is None else 100.0 * (n - paper) / paper})
    return rows


def format_table(rows: list[dict]) -> str:
    width = max(len("kind"), *(len(r["kind"]) for r in rows))
    head = (f"{'kind':<{width}} {'game cond.':<11} {'input':<18} {'params':>12} {'x base':>7} "
            f"{'paper':>12} {'diff':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        cond = f"one-hot {r['num_games']}" if r["game_conditioning"] else "none"
        inp = f"{r['input']} {'x'.join(map(str, r['obs_shape']))}/{r['num_actions']}"
        paper = "-" if r["paper"] is None else f"{r['paper']:,}"
        diff = "-" if r["diff_pct"] is None else f"{r['diff_pct']:+.3f}%"
        lines.append(f"{r['kind']:<{width}} {cond:<11} {inp:<18} {r['params']:>12,} "
                     f"{r['x_base']:>7.3f} {paper:>12} {diff:>9}")
    return "\n".join(lines)


LAYOUT_NOTES = (
    "nature_cnn = Nature CNN -> FC 1024 -> (512, 512) per head;",
    "shared_decoder = the same with one (512, 512) stack for both heads;",
    f"resnet = IMPALA CNN {RESNET_CHANNELS} x {RESNET_BLOCKS} blocks -> FC 1024 -> (512, 512) per "
    "head (inferred, see docs/models.md);",
    f"minatar_cnn = conv {MINATAR_CHANNELS}-3x3 (valid) -> FC 256 -> (128,) per head;",
    f"minatar_resnet = conv {MINATAR_CHANNELS}-3x3 (padded) + {MINATAR_RESNET_BLOCKS} residual "
    "blocks, no pooling -> FC 256 -> (128,) per head;",
    "minatar_shared_decoder = minatar_cnn with one (128,) stack for both heads;",
    "minatar_mlp = the flattened grid (no convolution) -> FC 256 -> (256,) per head "
    "(gymnax-blines' MinAtar PPO MLP in this layout).",
    "Game conditioning concatenates a one-hot game id onto the flattened encoder output; "
    "x base = params / the input's base model (nature_cnn, minatar_cnn) with the same conditioning.",
)


def main() -> None:
    print("BYOT actor-critic parameter counts (paper figures: Appendix D/E, 4x84x84, 18 actions)")
    print(format_table(parameter_table()))
    print("\nLayouts:\n" + "\n".join(LAYOUT_NOTES))


if __name__ == "__main__":
    main()


__all__ = ["parameter_table", "format_table"]
