"""Our statistics (``byot_ray.metrics``) equal rliable's (Agarwal et al. 2021) on the same
scores: the aggregates exactly, the stratified-bootstrap intervals and performance
profiles within Monte-Carlo error.

rliable 1.2.0 (the newest) installs, and ``rliable.metrics`` imports, with our
numpy/scipy/pandas. ``rliable.library`` (``get_interval_estimates``,
``create_performance_profile``) does not: it needs ``arch < 8``, and every arch 7.x fails
to import with pandas 3 (``deprecate_kwarg()`` changed), while arch 8 dropped the
``random_state`` argument rliable passes. So the intervals are checked against rliable
itself where ``rliable.library`` imports (a pandas 2 environment), and always against a
line-by-line transcription of its StratifiedBootstrap (``_rliable_stratified_bootstrap``).
"""

import numpy as np
import pytest

from byot_ray import metrics, references

rl_metrics = pytest.importorskip("rliable.metrics")


def _rliable_library():
    try:
        from rliable import library
    except Exception as exc:  # noqa: BLE001 - see the module docstring
        return None, f"{type(exc).__name__}: {exc}"
    return library, ""


RLIABLE_LIBRARY, WHY_NOT = _rliable_library()


def _matrices():
    rng = np.random.default_rng(3)
    paper = np.array([list(references.paper_hns(c).values())
                      for c in ("online_byot", "offline_byot", "ppo_expert")])
    return [rng.normal(1.0, 2.0, size=(1, 40)), rng.gamma(1.5, 1.0, size=(5, 18)),
            rng.uniform(-0.2, 1.4, size=(3, 5)), paper[:1], paper]


def _rliable_aggregates(x):
    return {"iqm": rl_metrics.aggregate_iqm(x), "median": rl_metrics.aggregate_median(x),
            "mean": rl_metrics.aggregate_mean(x),
            "capped_mean": 1.0 - rl_metrics.aggregate_optimality_gap(x, gamma=1)}


@pytest.mark.parametrize("x", _matrices(), ids=["1x40", "5x18", "3x5", "paper_byot", "paper_3x40"])
def test_aggregates_equal_rliable(x):
    ours, theirs = metrics.aggregate(x), _rliable_aggregates(x)
    for stat in metrics.AGGREGATES:
        assert ours[stat] == pytest.approx(theirs[stat], rel=1e-12, abs=1e-12), stat


def test_paper_headline_iqm_through_rliable():
    for column, iqm in references.PAPER_HEADLINE_IQM.items():
        x = np.array([list(references.paper_hns(column).values())])
        assert rl_metrics.aggregate_iqm(x) == pytest.approx(iqm, abs=5e-4)


def _rliable_stratified_bootstrap(x, fn, reps, seed, confidence=0.95):
    """rliable.library.get_interval_estimates (method="percentile", task_bootstrap=False):
    StratifiedBootstrap.update_indices draws np.random.choice(num_runs, (runs, games)) for
    every replicate (so each game's runs are resampled within that game), the statistic is
    applied to ``x[indices, game]``, and arch's percentile interval is
    np.percentile(replicates, [2.5, 97.5])."""
    np.random.seed(seed)
    n, m = x.shape
    games = np.ogrid[slice(0), slice(m)][1]
    replicates = []
    for _ in range(reps):
        indices = np.random.choice(n, x.shape, replace=True)
        replicates.append(fn(x[indices, games]))
    alpha = 100 * (1 - confidence) / 2
    return np.percentile(np.array(replicates), [alpha, 100 - alpha], axis=0)


STATS = {"iqm": rl_metrics.aggregate_iqm, "median": rl_metrics.aggregate_median,
         "mean": rl_metrics.aggregate_mean,
         "capped_mean": lambda s: 1.0 - rl_metrics.aggregate_optimality_gap(s, gamma=1)}


@pytest.mark.parametrize("stat", metrics.AGGREGATES)
def test_intervals_equal_rliables_stratified_bootstrap(stat):
    x = np.random.default_rng(7).gamma(1.2, 1.0, size=(5, 12))
    reps = 4000
    _, lo, hi = metrics.stratified_bootstrap_ci(x, stat, reps=reps, seed=1)
    their_lo, their_hi = _rliable_stratified_bootstrap(x, STATS[stat], reps=reps, seed=1)
    width = their_hi - their_lo
    assert width > 0.05
    # two independent Monte-Carlo estimates of the same percentiles
    assert lo == pytest.approx(their_lo, abs=0.08 * width)
    assert hi == pytest.approx(their_hi, abs=0.08 * width)


@pytest.mark.skipif(RLIABLE_LIBRARY is None, reason=f"rliable.library does not import here: {WHY_NOT}")
def test_intervals_and_profiles_equal_rliable_itself():
    x = np.random.default_rng(7).gamma(1.2, 1.0, size=(5, 12))
    reps = 4000
    for stat in metrics.AGGREGATES:
        _, lo, hi = metrics.stratified_bootstrap_ci(x, stat, reps=reps, seed=1)
        _, ci = RLIABLE_LIBRARY.get_interval_estimates(
            {"m": x}, lambda s: np.array([STATS[stat](s)]), reps=reps)
        width = ci["m"][1, 0] - ci["m"][0, 0]
        assert lo == pytest.approx(ci["m"][0, 0], abs=0.08 * width)
        assert hi == pytest.approx(ci["m"][1, 0], abs=0.08 * width)
    taus = np.linspace(0, 3, 31)
    profiles, bands = RLIABLE_LIBRARY.create_performance_profile({"m": x}, taus, reps=reps)
    np.testing.assert_allclose(metrics.performance_profile(x, taus), profiles["m"], rtol=0, atol=1e-12)
    lo, hi = metrics.performance_profile_ci(x, taus, reps=reps)
    np.testing.assert_allclose(lo, bands["m"][0], atol=0.05)
    np.testing.assert_allclose(hi, bands["m"][1], atol=0.05)


def test_performance_profile_equals_rliables_score_distribution():
    """rliable.library.run_score_deviation: np.mean(scores > tau), for each tau."""
    x = np.random.default_rng(5).normal(0.8, 1.0, size=(3, 20))
    taus = np.linspace(-2, 4, 61)
    expected = np.array([np.mean(x > t) for t in taus])
    np.testing.assert_array_equal(metrics.performance_profile(x, taus), expected)
    single = x[:1]  # one run: the fraction of games above tau
    assert metrics.performance_profile(single, [0.8])[0] == np.sum(single > 0.8) / 20
    lo, hi = metrics.performance_profile_ci(x, taus, reps=3000, seed=2)
    their_lo, their_hi = _rliable_stratified_bootstrap(
        x, lambda s: np.array([np.mean(s > t) for t in taus]), reps=3000, seed=2)
    assert np.all(lo <= expected + 1e-12) and np.all(expected <= hi + 1e-12)
    np.testing.assert_allclose(lo, their_lo, atol=0.04)
    np.testing.assert_allclose(hi, their_hi, atol=0.04)
