"""Reference scores BYOT's results are normalised against and compared with.

The human/random Atari scores, the suites, the paper's per-game scores (Tables VI/VII)
and the MinAtar random/expert references live as data files under ``byot_ray/data/``;
this module is the one place that reads them, so that a game name is resolved and a
score normalised the same way everywhere (HNS for Atari, ENS for MinAtar).
"""
from __future__ import annotations

import csv
import difflib
import functools
import json
import re
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from byot_ray.reporting.metrics import normalized

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
REFERENCE_DIR = DATA_DIR / "reference"
ATARI40_CSV = REFERENCE_DIR / "atari40_paper_scores.csv"
ATARI_EXTRA_CSV = REFERENCE_DIR / "atari_extra_human_random.csv"
SUITES_CSV = REFERENCE_DIR / "suites.csv"
MINATAR_REFERENCE_JSON = DATA_DIR / "minatar_reference.json"

#: Column names of ``atari40_paper_scores.csv`` holding a method's per-game raw scores.
PAPER_METHOD_COLUMNS = (
    "ppo_expert", "online_byot", "pcgrad_a2c", "mt_impala",
    "offline_byot", "mgdt", "scaled_ql",
)
#: Headline IQM-HNS reported in the paper (fractions), for the sanity check.
PAPER_HEADLINE_IQM = {"online_byot": 1.527, "offline_byot": 3.695, "ppo_expert": 6.392}


class UnknownGameError(KeyError, ValueError):
    """Raised for a game name not in a reference table (is both KeyError and ValueError)."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


# ---------------------------------------------------------------------------------------
# reference tables
# ---------------------------------------------------------------------------------------
def _canon(name: str) -> str:
    """Loose key for game names: 'ALE/SpaceInvaders-v5', 'space_invaders',
    'SpaceInvadersNoFrameskip-v4' -> 'spaceinvaders'."""
    s = str(name).strip()
    if "/" in s:
        s = s.rsplit("/", 1)[1]
    s = re.sub(r"-v\d+$", "", s)
    s = re.sub(r"(NoFrameskip|Deterministic)$", "", s)
    return re.sub(r"[^0-9a-z]", "", s.lower())


def _resolve(name: str, table: Mapping[str, object], what: str = "game") -> str:
    """Return the key of ``table`` matching ``name`` exactly, else by loose match."""
    if name in table:
        return name
    canon = _canon(name)
    for key in table:
        if _canon(key) == canon:
            return key
    close = difflib.get_close_matches(str(name), list(table), n=5, cutoff=0.4)
    if not close:
        close = difflib.get_close_matches(canon, [_canon(k) for k in table], n=5, cutoff=0.4)
        close = [k for k in table if _canon(k) in close]
    raise UnknownGameError(
        f"unknown {what} {name!r}; closest: {close or 'none'} "
        f"(known: {len(table)} names)"
    )


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@functools.lru_cache(maxsize=None)
def _atari40_rows() -> tuple[dict[str, str], ...]:
    return tuple(_read_csv(ATARI40_CSV))


@functools.lru_cache(maxsize=None)
def _human_random() -> dict[str, tuple[float, float]]:
    table: dict[str, tuple[float, float]] = {}
    for path in (ATARI40_CSV, ATARI_EXTRA_CSV):
        for row in _read_csv(path):
            game = row["game"].strip()
            if game in table:
                raise ValueError(f"game {game!r} appears twice in the reference csvs")
            table[game] = (float(row["human"]), float(row["random"]))
    return table


def human_random_table() -> dict[str, tuple[float, float]]:
    """{game: (human, random)} for every Atari game in the two reference csvs."""
    return dict(_human_random())


def human_random(game: str) -> tuple[float, float]:
    """(human, random) reference scores of an Atari game (CamelCase as in the csv;
    'space_invaders', 'ALE/SpaceInvaders-v5' etc. are also accepted)."""
    table = _human_random()
    return table[_resolve(game, table)]


def canonical_game(game: str) -> str:
    """The csv spelling of an Atari game name."""
    return _resolve(game, _human_random())


@functools.lru_cache(maxsize=None)
def _suites() -> dict[str, tuple[str, ...]]:
    return {r["suite"].strip(): tuple(r["games"].split()) for r in _read_csv(SUITES_CSV)}


def suite_games(suite: str) -> list[str]:
    """Games of a suite in ``suites.csv`` (atari40, atari18, minatar5)."""
    s = _suites()
    return list(s[_resolve(suite, s, "suite")])


# ---------------------------------------------------------------------------------------
# the paper's per-game scores (Tables VI/VII)
# ---------------------------------------------------------------------------------------
def paper_scores(column: str) -> dict[str, float]:
    """{game: value} of a column of ``atari40_paper_scores.csv`` (paper Tables VI/VII):
    human, random, ppo_expert, online_byot, pcgrad_a2c, mt_impala, offline_byot, mgdt,
    scaled_ql. Games in the paper's (alphabetical) order."""
    rows = _atari40_rows()
    columns = {c: c for c in rows[0] if c != "game"}
    col = _resolve(column, columns, "column")
    return {r["game"].strip(): float(r[col]) for r in rows}


def paper_hns(column: str) -> dict[str, float]:
    """Human-normalised per-game scores of a paper column."""
    return {g: human_normalized(g, s) for g, s in paper_scores(column).items()}


def paper_games() -> list[str]:
    """Games of ``atari40_paper_scores.csv``, in the paper's (alphabetical) order."""
    return [r["game"] for r in _atari40_rows()]


# ---------------------------------------------------------------------------------------
# per-game normalisation
# ---------------------------------------------------------------------------------------
def human_normalized(game: str, score: float) -> float:
    """HNS = (score - random) / (human - random), references from the csvs."""
    human, rand = human_random(game)
    return normalized(score, rand, human)


def _ref_value(v) -> float:
    if isinstance(v, Mapping):
        for key in ("score", "mean"):
            if key in v:
                return float(v[key])
        raise KeyError(f"reference entry has no 'score'/'mean': {v!r}")
    return float(v)


def expert_normalized(game: str, score: float, random: Mapping[str, float],
                      expert: Mapping[str, float]) -> float:
    """ENS = (score - random[game]) / (expert[game] - random[game]).

    ``random``/``expert`` map game -> score; entries may also be the dicts of
    ``minatar_reference()`` (``{"score": ..., ...}``).
    """
    lo = _ref_value(random[_resolve(game, random)])
    hi = _ref_value(expert[_resolve(game, expert)])
    return normalized(score, lo, hi)


def normalize_scores(scores: Mapping[str, float | Sequence[float]],
                     normalizer: Callable[[str, float], float] = human_normalized
                     ) -> dict[str, float | list[float]]:
    """Apply ``normalizer(game, score)`` to every value (scalars or per-seed lists)."""
    out: dict[str, float | list[float]] = {}
    for game, v in scores.items():
        if np.ndim(v) == 0:
            out[game] = normalizer(game, float(v))
        else:
            out[game] = [normalizer(game, float(x)) for x in np.asarray(v).ravel()]
    return out


# ---------------------------------------------------------------------------------------
# MinAtar references
# ---------------------------------------------------------------------------------------
def minatar_reference(path: str | Path | None = None) -> dict:
    """Contents of ``byot_ray/data/minatar_reference.json``:
    ``{"random": {game: {"score": mean, "std", "stderr", "episodes", ...}},
    "expert": {...} (may be absent), "commands": {...}, "machine": ...}``.
    Returns {} when the file does not exist."""
    p = Path(path) if path is not None else MINATAR_REFERENCE_JSON
    if not p.exists():
        return {}
    with open(p) as f:
        return json.load(f)


def minatar_reference_scores(section: str = "random", path: str | Path | None = None
                             ) -> dict[str, float]:
    """{game: score} of one section ("random" / "expert") of the MinAtar reference
    (empty if the section is absent)."""
    ref = minatar_reference(path).get(section, {})
    return {g: _ref_value(v) for g, v in ref.items()}


def minatar_expert_normalized(game: str, score: float, path: str | Path | None = None) -> float:
    """ENS against the stored MinAtar random and expert references."""
    ref = minatar_reference(path)
    if "expert" not in ref or "random" not in ref:
        raise KeyError("minatar_reference.json lacks a 'random' or 'expert' section")
    return expert_normalized(game, score, ref["random"], ref["expert"])


# ---------------------------------------------------------------------------------------
# the fixed MinAtar reference (benchmarks/minatar_reference.py)
# ---------------------------------------------------------------------------------------
MINATAR_PPO_REFERENCE_JSON = REFERENCE_DIR / "minatar_ppo_reference.json"
#: A game whose reference lies less than this many points above random is flagged: its
#: normalised score would be decided by a sub-point range.
MIN_REFERENCE_RANGE = 1.0


def minatar_ppo_reference(path: str | Path | None = None) -> dict | None:
    """The fixed reference table (single-game PPO experts trained past the benchmark budget,
    on seeds of their own), or None where it has not been made yet."""
    p = Path(path) if path is not None else MINATAR_PPO_REFERENCE_JSON
    if not p.exists():
        return None
    with open(p) as f:
        return json.load(f)


def reference_points(ref: Mapping, mode: str = "greedy") -> dict[str, list[tuple[float, float]]]:
    """{game: [(score, stderr) per reference seed]} of one mode ("greedy" / "sampled")."""
    if mode not in ("greedy", "sampled"):
        raise ValueError(f"mode {mode!r}: one of 'greedy', 'sampled'")
    return {g: [(float(p["score"]), float(p["stderr"])) for p in by_mode[mode]["per_seed"]]
            for g, by_mode in ref["games"].items()}


def reference_scores(ref: Mapping, mode: str = "greedy") -> dict[str, float]:
    """{game: the reference's score} (the mean over its seeds) of one mode."""
    return {g: float(np.mean([s for s, _ in pts])) for g, pts in reference_points(ref, mode).items()}


#: What :func:`minatar_expert` names as the source of MinAtar's expert scores.
FIXED_REFERENCE_NAME = "the fixed reference (byot_ray/data/reference/minatar_ppo_reference.json, greedy)"
STORED_EXPERT_NAME = "the stored 1M-step experts (byot_ray/data/minatar_reference.json)"


def minatar_expert(games: Sequence[str] | None = None, fixed_path: str | Path | None = None
                   ) -> tuple[dict[str, float], str]:
    """The expert score per game that MinAtar's ENS divides by, and where it comes from.

    The fixed reference (single-game PPO trained past the benchmark budget on seeds of its
    own, greedy play) is the primary normaliser wherever its table exists and covers
    ``games``; until then the stored same-budget experts of ``minatar_reference.json``."""
    fixed = minatar_ppo_reference(fixed_path)
    if fixed is not None:
        scores = reference_scores(fixed, "greedy")
        if games is None or all(g in scores for g in games):
            return scores, FIXED_REFERENCE_NAME
    return minatar_reference_scores("expert"), STORED_EXPERT_NAME
