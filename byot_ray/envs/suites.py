"""Game names and suites: which games exist, and which a run plays.

Suites come from ``byot_ray/data/reference/suites.csv`` (paper Table IV plus MinAtar).
Atari names are EnvPool's CamelCase task names without ``-v5`` (``"MontezumaRevenge"``);
MinAtar names are the ``minatar`` package's module names (``"space_invaders"``).
"""

from __future__ import annotations

import csv
import difflib
import functools
from pathlib import Path
from typing import Literal

SUITES_CSV = Path(__file__).resolve().parent.parent / "data" / "reference" / "suites.csv"

MINATAR_GAMES: tuple[str, ...] = ("asterix", "breakout", "freeway", "seaquest", "space_invaders")


class UnknownGameError(ValueError):
    """A game or suite name nobody knows; the message lists the closest valid names."""


def _read_suites(path: Path = SUITES_CSV) -> dict[str, list[str]]:
    with open(path, newline="") as f:
        return {row["suite"].strip(): row["games"].split() for row in csv.DictReader(f)}


SUITES: dict[str, list[str]] = _read_suites()


@functools.cache
def atari_games() -> tuple[str, ...]:
    """Every Atari game EnvPool registers, as ``X`` for its ``X-v5`` task.

    ``envpool.list_all_envs()`` also lists MuJoCo, VizDoom, ... tasks, so we keep only
    the registry entries whose implementation module is ``envpool.atari`` (one per ALE ROM
    bundled with EnvPool).
    """
    from envpool.registration import registry  # deferred: optional (Atari only)

    return tuple(sorted(
        task_id[: -len("-v5")] for task_id, (import_path, _, _) in registry.specs.items()
        if import_path == "envpool.atari" and task_id.endswith("-v5")))


def closest_names(name: str, valid: list[str] | tuple[str, ...], n: int = 5) -> str:
    """Comma-separated closest valid names (case-insensitive difflib ratio), best first.

    Both "Breakout" and "breakout" are valid (Atari vs MinAtar), so names are scored
    one by one rather than through a lowercase lookup table."""
    def score(v: str) -> float:
        return difflib.SequenceMatcher(None, name.lower(), v.lower()).ratio()

    def exact_case(v: str) -> float:  # tie-break: "Breakuot" -> "Breakout" before "breakout"
        return difflib.SequenceMatcher(None, name, v).ratio()

    ranked = sorted(valid, key=lambda v: (score(v), exact_case(v)), reverse=True)
    close = [v for v in ranked[:n] if score(v) >= 0.5] or ranked[:n]  # else: what exists
    return ", ".join(close)


def game_kind(game: str) -> Literal["atari", "minatar"]:
    """``"minatar"`` for a MinAtar game, ``"atari"`` for an EnvPool Atari game."""
    if game in MINATAR_GAMES:
        return "minatar"
    if game in atari_games():
        return "atari"
    valid = MINATAR_GAMES + atari_games()
    raise UnknownGameError(f"unknown game {game!r}; closest: {closest_names(game, valid)}")


def resolve_games(suite: str, games: list[str] | None = None) -> list[str]:
    """The games a run plays: ``games`` when non-empty (``suite`` is then ignored),
    else the suite's. Every name is validated, and all must be of one kind, because the
    shared student needs one observation and action space."""
    if games:
        chosen = list(games)
    else:
        if suite not in SUITES:
            raise UnknownGameError(
                f"unknown suite {suite!r}; closest: {closest_names(suite, list(SUITES))}")
        chosen = list(SUITES[suite])
    kinds = {g: game_kind(g) for g in chosen}
    dupes = sorted({g for g in chosen if chosen.count(g) > 1})
    if dupes:
        raise ValueError(f"games listed more than once: {', '.join(dupes)}")
    if len(set(kinds.values())) > 1:
        by_kind = {k: [g for g in chosen if kinds[g] == k] for k in sorted(set(kinds.values()))}
        raise ValueError("a suite cannot mix Atari and MinAtar games: "
                         + "; ".join(f"{k}: {', '.join(v)}" for k, v in by_kind.items()))
    return chosen
