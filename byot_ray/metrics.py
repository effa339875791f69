"""Evaluation metrics for BYOT (SPEC.md section 2).

Pure functions, no Ray / torch dependency:

* per-game normalisation: human-normalised score (HNS) for Atari, expert-normalised
  score (ENS) for MinAtar, and a generic ``normalized``;
* aggregates over games: IQM, median, mean, capped mean, computed exactly as ``rliable``
  (Agarwal et al. 2021) does on a ``[num_runs, num_games]`` matrix;
* stratified-bootstrap percentile confidence intervals (vectorised numpy);
* the paper's per-game reference scores (Tables VI/VII) and a per-game table formatter.

All aggregate values are fractions: 1.0 means human (or expert) level.
"""
from __future__ import annotations

import csv
import difflib
import functools
import json
import math
import re
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np
from scipy.stats import trim_mean

DATA_DIR = Path(__file__).resolve().parent / "data"
REFERENCE_DIR = DATA_DIR / "reference"
ATARI40_CSV = REFERENCE_DIR / "atari40_paper_scores.csv"
ATARI_EXTRA_CSV = REFERENCE_DIR / "atari_extra_human_random.csv"
SUITES_CSV = REFERENCE_DIR / "suites.csv"
MINATAR_REFERENCE_JSON = DATA_DIR / "minatar_reference.json"

AGGREGATES = ("iqm", "median", "mean", "capped_mean")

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
# per-game normalisation
# ---------------------------------------------------------------------------------------
def normalized(score: float, low: float, high: float) -> float:
    """(score - low) / (high - low)."""
    low, high = float(low), float(high)
    if high == low:
        raise ValueError(f"degenerate normalisation: low == high == {low}")
    return (float(score) - low) / (high - low)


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
# aggregates (rliable conventions on a [..., num_runs, num_games] array)
# ---------------------------------------------------------------------------------------
def _iqm(x: np.ndarray) -> np.ndarray:
    flat = x.reshape(*x.shape[:-2], -1)
    return trim_mean(flat, 0.25, axis=-1)


def _median(x: np.ndarray) -> np.ndarray:
    return np.median(x.mean(axis=-2), axis=-1)


def _mean(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=-2).mean(axis=-1)


def _capped_mean(x: np.ndarray) -> np.ndarray:
    return np.minimum(x, 1.0).mean(axis=(-2, -1))


#: Vectorised statistics: take [..., runs, games], return [...].
#: iqm = 25%-trimmed mean over all runs x games (rliable.aggregate_iqm);
#: median / mean = over games of the per-game mean over runs (rliable);
#: capped_mean = mean over runs x games of min(score, 1) (= 1 - rliable optimality gap).
STATISTICS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "iqm": _iqm, "median": _median, "mean": _mean, "capped_mean": _capped_mean,
}


def _as_matrix(scores) -> tuple[np.ndarray, list[str] | None]:
    """dict game -> score | per-seed scores, or array [games] / [runs, games] ->
    ([runs, games] float array, game names or None)."""
    games = None
    if isinstance(scores, Mapping):
        if not scores:
            raise ValueError("no scores given")
        games = list(scores)
        cols = [np.atleast_1d(np.asarray(scores[g], dtype=float)).ravel() for g in games]
        lengths = {len(c) for c in cols}
        if len(lengths) != 1:
            raise ValueError(
                "every game needs the same number of runs, got "
                + ", ".join(f"{g}={len(c)}" for g, c in zip(games, cols)))
        x = np.stack(cols, axis=1)
    else:
        x = np.asarray(scores, dtype=float)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2:
            raise ValueError(f"expected [runs, games] scores, got shape {x.shape}")
    if x.size == 0:
        raise ValueError("no scores given")
    if not np.all(np.isfinite(x)):
        bad = np.argwhere(~np.isfinite(x))[:5].tolist()
        raise ValueError(f"non-finite scores at [run, game] {bad}"
                         + (f" (games {[games[j] for _, j in bad]})" if games else ""))
    return x, games


def aggregate(normalized: Mapping[str, float | Sequence[float]] | np.ndarray) -> dict[str, float]:
    """Aggregate normalised scores over games.

    ``normalized``: {game: normalised score} (or {game: [score per seed]}, or an array
    [games] / [seeds, games]). Returns {"iqm", "median", "mean", "capped_mean"} as
    fractions (1.0 = human). With one score per game this is the plain IQM
    (``scipy.stats.trim_mean(x, 0.25)``), median, mean and mean of min(x, 1).
    """
    x, _ = _as_matrix(normalized)
    return {k: float(STATISTICS[k](x)) for k in AGGREGATES}


def _statistic_fn(statistic) -> tuple[Callable[[np.ndarray], np.ndarray], bool]:
    """-> (fn, vectorised). A callable is called on one [runs, games] matrix at a time."""
    if callable(statistic):
        return statistic, False
    if statistic not in STATISTICS:
        raise ValueError(f"unknown statistic {statistic!r}; one of {list(STATISTICS)}")
    return STATISTICS[statistic], True


def bootstrap_distribution(scores: np.ndarray, statistic="iqm", reps: int = 2000,
                           seed: int | np.random.Generator = 0) -> np.ndarray:
    """Stratified-bootstrap replicates [reps] of ``statistic`` on ``scores`` [runs, games]:
    each replicate resamples the runs with replacement independently per game."""
    x, _ = _as_matrix(scores)
    n, m = x.shape
    fn, vectorised = _statistic_fn(statistic)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    reps = int(reps)
    if reps < 1:
        raise ValueError("reps must be >= 1")
    out = np.empty(reps, dtype=float)
    cols = np.arange(m)
    chunk = max(1, min(reps, 4_000_000 // max(1, n * m)))  # bound memory
    for start in range(0, reps, chunk):
        k = min(chunk, reps - start)
        idx = rng.integers(0, n, size=(k, n, m))
        resampled = x[idx, cols]  # [k, n, m]; column j drawn from game j only
        if vectorised:
            out[start:start + k] = fn(resampled)
        else:
            out[start:start + k] = [float(fn(r)) for r in resampled]
    return out


def stratified_bootstrap_ci(scores: np.ndarray, statistic="iqm", reps: int = 2000,
                            confidence: float = 0.95, seed: int = 0
                            ) -> tuple[float, float, float]:
    """(point, lo, hi): point estimate on ``scores`` [num_seeds, num_games] and the
    percentile stratified-bootstrap interval (rliable's default 'percentile' method).

    ``statistic``: "iqm" | "median" | "mean" | "capped_mean" or a callable taking a
    [seeds, games] matrix and returning a float.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    x, _ = _as_matrix(scores)
    fn, _ = _statistic_fn(statistic)
    point = float(fn(x))
    dist = bootstrap_distribution(x, statistic, reps=reps, seed=seed)
    alpha = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(dist, [alpha, 100.0 - alpha])
    return point, float(lo), float(hi)


def aggregate_with_ci(scores: Mapping[str, Sequence[float]], reps: int = 2000,
                      confidence: float = 0.95, seed: int = 0) -> dict[str, dict]:
    """{stat: {"point": p, "ci": [lo, hi]}} for iqm/median/mean/capped_mean.

    ``scores``: {game: [normalised score per seed]} (same number of seeds per game).
    Each statistic uses its own bootstrap stream derived from ``seed``.
    """
    x, _ = _as_matrix(scores)
    out = {}
    for i, stat in enumerate(AGGREGATES):
        p, lo, hi = stratified_bootstrap_ci(x, stat, reps=reps, confidence=confidence,
                                            seed=seed + i)
        out[stat] = {"point": p, "ci": [lo, hi]}
    return out


# ---------------------------------------------------------------------------------------
# paper reference scores and per-game tables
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


def _game_order(games: Iterable[str]) -> list[str]:
    order = {g: i for i, g in enumerate(r["game"] for r in _atari40_rows())}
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
    method to compare with (see ``PAPER_METHOD_COLUMNS``). ``games``: rows to show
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
