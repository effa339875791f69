"""Statistics for BYOT's evaluation (SPEC.md section 2).

Pure functions on numbers only, no Ray / torch dependency and no reference data (that
is ``byot_ray.reporting.references``), so the aggregates and intervals can be checked against
``rliable`` on their own:

* ``normalized``: the affine per-game normalisation every normaliser reduces to;
* aggregates over games: IQM, median, mean, capped mean, computed exactly as ``rliable``
  (Agarwal et al. 2021) does on a ``[num_runs, num_games]`` matrix;
* stratified-bootstrap percentile confidence intervals (vectorised numpy).

All aggregate values are fractions: 1.0 means human (or expert) level.
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.stats import trim_mean

AGGREGATES = ("iqm", "median", "mean", "capped_mean")


# ---------------------------------------------------------------------------------------
# per-game normalisation
# ---------------------------------------------------------------------------------------
def normalized(score: float, low: float, high: float) -> float:
    """(score - low) / (high - low)."""
    low, high = float(low), float(high)
    if high == low:
        raise ValueError(f"degenerate normalisation: low == high == {low}")
    return (float(score) - low) / (high - low)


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
    fn, vectorised = _statistic_fn(statistic)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    reps = int(reps)
    if reps < 1:
        raise ValueError("reps must be >= 1")
    out = np.empty(reps, dtype=float)
    for start, resampled in _resampled_runs(x, reps, rng):
        out[start:start + len(resampled)] = fn(resampled) if vectorised else [float(fn(r)) for r in resampled]
    return out


def _resampled_runs(x: np.ndarray, reps: int, rng: np.random.Generator):
    """Yield (first replicate, [k, runs, games]) chunks of the stratified bootstrap: column j
    of every replicate drawn with replacement from game j's runs only (chunks bound memory)."""
    n, m = x.shape
    cols = np.arange(m)
    chunk = max(1, min(reps, 4_000_000 // max(1, n * m)))
    for start in range(0, reps, chunk):
        k = min(chunk, reps - start)
        yield start, x[rng.integers(0, n, size=(k, n, m)), cols]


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




def difference_ci(a: np.ndarray, b: np.ndarray, statistic="iqm", reps: int = 2000,
                  confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(point, lo, hi) of ``statistic(a) - statistic(b)``: is variant ``a`` better or worse than
    ``b``? ``a`` and ``b``: [runs, games] matrices over the same games (their run counts may
    differ). Each replicate draws both by the stratified bootstrap of
    ``bootstrap_distribution``, independently (``a`` with ``seed``'s stream, ``b`` with its
    own), and the interval is the percentile interval of the replicates' differences."""
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    x, _ = _as_matrix(a)
    y, _ = _as_matrix(b)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"a has {x.shape[1]} games and b {y.shape[1]}: a difference needs the same games")
    fn, _ = _statistic_fn(statistic)
    point = float(fn(x)) - float(fn(y))
    dist = (bootstrap_distribution(x, statistic, reps=reps, seed=np.random.default_rng([seed, 0]))
            - bootstrap_distribution(y, statistic, reps=reps, seed=np.random.default_rng([seed, 1])))
    alpha = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(dist, [alpha, 100.0 - alpha])
    return point, float(lo), float(hi)


def reference_normalized_ci(raw: Mapping[str, Sequence[float]], low: Mapping[str, float],
                            reference: Mapping[str, Sequence[tuple[float, float]]], statistic="iqm",
                            reps: int = 2000, confidence: float = 0.95, seed: int = 0
                            ) -> tuple[float, float, float]:
    """(point, lo, hi) of ``statistic`` over games of (raw - low) / (ref - low), where the
    reference ``ref`` is itself uncertain.

    ``raw``: {game: [raw score per run]}; ``low``: {game: random score}; ``reference``:
    {game: [(mean, stderr) per reference seed]}. The point uses ref = the mean over the
    reference's seeds. A replicate resamples the runs exactly as ``bootstrap_distribution``
    does (stratified by game, the same stream for the same ``seed``) and, independently, the
    reference: its seeds with replacement, each seed's mean moved by its stderr times a
    standard normal, ref = the mean of those. So the interval carries both the runs' spread
    and the reference's (a reference of one seed with stderr 0 gives exactly the interval of
    the exactly-normalised scores).
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    games = list(raw)
    missing = [g for g in games if g not in low or not reference.get(g)]
    if missing:
        raise ValueError(f"no random or reference score for {missing}")
    x = np.array([np.asarray(raw[g], dtype=float) for g in games]).T  # [runs, games]
    lo_ = np.array([float(low[g]) for g in games])
    ref = [np.asarray(reference[g], dtype=float).reshape(-1, 2) for g in games]
    ref_point = np.array([r[:, 0].mean() for r in ref])
    if np.any(ref_point <= lo_):
        bad = [g for g, r, lo in zip(games, ref_point, lo_) if r <= lo]
        raise ValueError(f"reference not above random for {bad}")
    fn, vectorised = _statistic_fn(statistic)
    point = float(fn((x - lo_) / (ref_point - lo_)))
    rng = np.random.default_rng(seed)
    rng_ref = np.random.default_rng([seed, 1])
    m = x.shape[1]
    reps = int(reps)
    out = np.empty(reps, dtype=float)
    for start, resampled in _resampled_runs(x, reps, rng):  # the runs as bootstrap_distribution draws them
        k = len(resampled)
        refs = np.empty((k, m))
        for j, r in enumerate(ref):
            pick = rng_ref.integers(0, len(r), size=(k, len(r)))
            refs[:, j] = (r[pick, 0] + r[pick, 1] * rng_ref.standard_normal((k, len(r)))).mean(axis=1)
        normed = (resampled - lo_) / (refs - lo_)[:, None, :]
        out[start:start + k] = fn(normed) if vectorised else [float(fn(v)) for v in normed]
    alpha = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(out, [alpha, 100.0 - alpha])
    return point, float(lo), float(hi)

# ---------------------------------------------------------------------------------------
# one run: intervals over its evaluation episodes
# ---------------------------------------------------------------------------------------
def episode_bootstrap_ci(episodes: Mapping[str, Sequence[float]], statistic="iqm",
                         reps: int = 2000, confidence: float = 0.95, seed: int = 0
                         ) -> tuple[float, float, float]:
    """(point, lo, hi) of an aggregate of one run whose games each have several episodes.

    With one seed, rliable's resampling of runs has nothing to resample; what is uncertain
    is each game's mean over its episodes. So each game is its own stratum: a replicate
    resamples that game's episodes with replacement, takes their mean, and applies
    ``statistic`` to the per-game means. The point estimate is ``statistic`` of the
    per-game means, the number logged as ``eval/<norm>_<stat>``. ``episodes``:
    {game: [normalised score per episode]}; games may have different episode counts.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    if not episodes:
        raise ValueError("no scores given")
    fn, _ = _statistic_fn(statistic)
    cols = [np.asarray(v, dtype=float).ravel() for v in episodes.values()]
    if any(c.size == 0 or not np.all(np.isfinite(c)) for c in cols):
        bad = [g for g, c in zip(episodes, cols) if c.size == 0 or not np.all(np.isfinite(c))]
        raise ValueError(f"games without finite episode scores: {bad}")
    point = float(fn(np.array([[c.mean() for c in cols]])))
    rng = np.random.default_rng(seed)
    means = np.stack([c[rng.integers(0, c.size, size=(int(reps), c.size))].mean(axis=1)
                      for c in cols], axis=1)  # [reps, games]
    dist = np.array([float(fn(m[None, :])) for m in means]) if callable(statistic) \
        else fn(means[:, None, :])
    alpha = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(dist, [alpha, 100.0 - alpha])
    return point, float(lo), float(hi)


# ---------------------------------------------------------------------------------------
# performance profiles (rliable's score distributions)
# ---------------------------------------------------------------------------------------
def performance_profile(scores, taus: Sequence[float]) -> np.ndarray:
    """Fraction of all (run, game) normalised scores above each threshold in ``taus``:
    rliable's ``score_distributions`` (``create_performance_profile`` default), the
    paper-style "fraction of games with score > tau" when there is one run."""
    x, _ = _as_matrix(scores)
    t = np.asarray(taus, dtype=float)
    return (x[None, :, :] > t[:, None, None]).mean(axis=(1, 2))


def performance_profile_ci(scores, taus: Sequence[float], reps: int = 2000,
                           confidence: float = 0.95, seed: int = 0
                           ) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) [len(taus)] percentile stratified-bootstrap band of
    :func:`performance_profile` (runs resampled per game, as rliable does)."""
    x, _ = _as_matrix(scores)
    n, m = x.shape
    t = np.asarray(taus, dtype=float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(int(reps), n, m))
    resampled = x[idx, np.arange(m)]  # [reps, n, m]
    dist = (resampled[:, None, :, :] > t[None, :, None, None]).mean(axis=(2, 3))  # [reps, taus]
    alpha = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(dist, [alpha, 100.0 - alpha], axis=0)
    return lo, hi
