"""The paper's per-game results tables (Tables VI/VII), with our scores beside them.

Kept apart from the statistics and the reference data so that the report layout can
change without touching how scores are normalised or aggregated.
"""
from __future__ import annotations

import math
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from byot_ray.reporting.metrics import AGGREGATES, aggregate
from byot_ray.reporting.references import (canonical_game, human_normalized, human_random, paper_games,
                                           paper_scores)


def _game_order(games: Iterable[str]) -> list[str]:
    order = {g: i for i, g in enumerate(paper_games())}
    return sorted(games, key=lambda g: (order.get(g, len(order)), g))


def _ref_low_high(game: str, normalizer) -> tuple[float | None, float | None]:
    """(random, human) for the table's reference columns, when the normaliser is
    the Atari HNS; otherwise recovered from the normaliser when it is affine."""
    if normalizer is human_normalized:
        try:
            h, r = human_random(game)
            return r, h
        except KeyError:
            return None, None
    try:  # any affine normaliser: f(s) = (s - lo) / (hi - lo)
        f0, f1 = normalizer(game, 0.0), normalizer(game, 1.0)
        slope = f1 - f0
        if slope == 0:
            return None, None
        lo = -f0 / slope
        return lo, lo + 1.0 / slope
    except (KeyError, ValueError, ZeroDivisionError):
        return None, None


def paper_table(ours: Mapping[str, float], column: str,
                normalizer: Callable[[str, float], float] = human_normalized,
                games: Sequence[str] | None = None) -> list[dict]:
    """Per-game rows in the layout of the paper's Tables VI/VII.

    ``ours``: {game: raw score} (a per-seed list is averaged). ``column``: the paper
    method to compare with (see ``references.PAPER_METHOD_COLUMNS``). ``games``: rows to show
    (default: the games in ``ours``, in the paper's order). Each row: game, random,
    human, paper, ours, paper_norm, ours_norm (None where unavailable; for the default
    HNS normaliser, random/human are the HNS references).
    """
    paper = paper_scores(column)
    ours_c: dict[str, float] = {}
    for g, v in ours.items():
        try:
            key = canonical_game(g)
        except KeyError:
            key = g
        ours_c[key] = float(np.mean(v))
    if games is None:
        rows_games = _game_order(ours_c)
    else:
        rows_games = []
        for g in games:
            try:
                rows_games.append(canonical_game(g))
            except KeyError:
                rows_games.append(g)
    rows = []
    for g in rows_games:
        lo, hi = _ref_low_high(g, normalizer)
        p = paper.get(g)
        o = ours_c.get(g)

        def norm(s):
            if s is None:
                return None
            try:
                return float(normalizer(g, s))
            except (KeyError, ValueError, ZeroDivisionError):
                return None
        rows.append({"game": g, "random": lo, "human": hi, "paper": p, "ours": o,
                     "paper_norm": norm(p), "ours_norm": norm(o)})
    return rows


def _fmt_num(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:,.1f}"


def _fmt_pct(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{100.0 * v:.1f}%"


def format_paper_table(rows: Sequence[Mapping], method_name: str = "paper",
                       ours_name: str = "ours", norm_name: str = "HNS",
                       with_aggregates: bool = True) -> str:
    """Markdown table of ``paper_table`` rows, with IQM/median/mean/capped-mean footer
    rows computed on the games where each side has a score."""
    head = ["Game", "Random", "Human", method_name, ours_name,
            f"{method_name} {norm_name}", f"{ours_name} {norm_name}"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * 6) + "|"]
    for r in rows:
        lines.append("| " + " | ".join([
            str(r["game"]), _fmt_num(r["random"]), _fmt_num(r["human"]),
            _fmt_num(r["paper"]), _fmt_num(r["ours"]),
            _fmt_pct(r["paper_norm"]), _fmt_pct(r["ours_norm"])]) + " |")
    if with_aggregates:
        pn = {r["game"]: r["paper_norm"] for r in rows if r["paper_norm"] is not None}
        on = {r["game"]: r["ours_norm"] for r in rows if r["ours_norm"] is not None}
        pa = aggregate(pn) if pn else None
        oa = aggregate(on) if on else None
        for stat in AGGREGATES:
            lines.append(
                f"| **{stat.replace('_', ' ')}** ({len(pn)} / {len(on)} games) | | | | | "
                f"{_fmt_pct(pa[stat]) if pa else '-'} | {_fmt_pct(oa[stat]) if oa else '-'} |")
    return "\n".join(lines)


def paper_table_markdown(ours: Mapping[str, float], column: str,
                         normalizer: Callable[[str, float], float] = human_normalized,
                         games: Sequence[str] | None = None, ours_name: str = "ours",
                         norm_name: str = "HNS") -> str:
    """``format_paper_table(paper_table(...))`` in one call."""
    rows = paper_table(ours, column, normalizer, games)
    return format_paper_table(rows, method_name=column, ours_name=ours_name,
                              norm_name=norm_name)
