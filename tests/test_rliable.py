"""Our statistics (``byot_ray.reporting.metrics``) equal rliable's (Agarwal et al. 2021) on the same
scores, each computed by rliable's own code:

* the aggregates IQM / median / mean / capped mean (``rliable.metrics``): exactly;
* the percentile stratified-bootstrap intervals of each aggregate
  (``rliable.library.get_interval_estimates``): within Monte-Carlo error, 8% of the
  interval's width (the two bootstraps draw from different generators, so they are two
  independent estimates of the same percentiles; at 4000 replicates the gap over 20 seeds
  stayed under 5.1%);
* the performance profile (``rliable.library.create_performance_profile``, score
  distributions): exactly, and its 95% band within two steps of the profile's
  1/(runs * games) grid (over 20 seeds the gap stayed within one).

Why ``rliable.library`` imports: rliable 1.2.0 (the newest on PyPI) requires ``arch<8``.
arch 8 dropped the ``random_state`` argument rliable passes, and every arch 7.x fails to
import with pandas 3 (``pandas.util._decorators.deprecate_kwarg`` changed its signature).
So the test extras pin ``pandas<3``; every other dependency accepts pandas 2 (ray[data]
needs >=2.2.3, mlflow <4), and pip resolves pandas 2.3.x with arch 7.2. If rliable is
installed but ``rliable.library`` does not import, these tests fail rather than skip.
"""

import numpy as np
import pytest

from byot_ray.reporting import metrics, references

rl_metrics = pytest.importorskip("rliable.metrics")
try:
    from rliable import library as rl_library
except Exception as exc:  # noqa: BLE001 - see the module docstring
    raise ImportError("rliable.library does not import; the test extras pin pandas<3 so that "
                      "arch 7.x (rliable needs arch<8) imports: is pandas 3 installed?") from exc


def _matrices():
    rng = np.random.default_rng(3)
    paper = np.array([list(references.paper_hns(c).values())
                      for c in ("online_byot", "offline_byot", "ppo_expert")])
    return [rng.normal(1.0, 2.0, size=(1, 40)), rng.gamma(1.5, 1.0, size=(5, 18)),
            rng.uniform(-0.2, 1.4, size=(3, 5)), paper[:1], paper]


MATRIX_IDS = ["1x40", "5x18", "3x5", "paper_byot", "paper_3x40"]

STATS = {"iqm": rl_metrics.aggregate_iqm, "median": rl_metrics.aggregate_median,
         "mean": rl_metrics.aggregate_mean,
         "capped_mean": lambda s: 1.0 - rl_metrics.aggregate_optimality_gap(s, gamma=1)}


@pytest.mark.parametrize("x", _matrices(), ids=MATRIX_IDS)
def test_aggregates_equal_rliable(x):
    ours = metrics.aggregate(x)
    for stat in metrics.AGGREGATES:
        assert ours[stat] == pytest.approx(STATS[stat](x), rel=1e-12, abs=1e-12), stat


def test_paper_headline_iqm_through_rliable():
    for column, iqm in references.PAPER_HEADLINE_IQM.items():
        x = np.array([list(references.paper_hns(column).values())])
        assert rl_metrics.aggregate_iqm(x) == pytest.approx(iqm, abs=5e-4)


def _interval_matrices():
    """A 5-run x 12-game gamma sample and the paper's three columns as 3 runs x 40 games."""
    return {"gamma_5x12": np.random.default_rng(7).gamma(1.2, 1.0, size=(5, 12)),
            "paper_3x40": _matrices()[-1]}


@pytest.mark.parametrize("name", ["gamma_5x12", "paper_3x40"])
@pytest.mark.parametrize("stat", metrics.AGGREGATES)
def test_intervals_equal_rliable_get_interval_estimates(stat, name):
    x = _interval_matrices()[name]
    reps = 4000
    point, lo, hi = metrics.stratified_bootstrap_ci(x, stat, reps=reps, seed=1)
    # rliable's StratifiedBootstrap draws with np.random.choice (the global generator)
    np.random.seed(1)
    their_point, ci = rl_library.get_interval_estimates(
        {"m": x}, lambda s: np.array([STATS[stat](s)]), method="percentile", reps=reps,
        confidence_interval_size=0.95)
    assert point == pytest.approx(their_point["m"][0], rel=1e-12, abs=1e-12)
    their_lo, their_hi = ci["m"][0, 0], ci["m"][1, 0]
    width = their_hi - their_lo
    assert width > 0.05
    assert lo == pytest.approx(their_lo, abs=0.08 * width)
    assert hi == pytest.approx(their_hi, abs=0.08 * width)


@pytest.mark.parametrize("name", ["gamma_5x12", "paper_3x40"])
def test_performance_profile_equals_rliable_create_performance_profile(name):
    x = _interval_matrices()[name]
    taus = np.linspace(0, 3, 31)
    reps = 4000
    np.random.seed(2)
    profiles, bands = rl_library.create_performance_profile({"m": x}, taus, reps=reps)
    ours = metrics.performance_profile(x, taus)
    np.testing.assert_allclose(ours, profiles["m"], rtol=0, atol=1e-12)
    lo, hi = metrics.performance_profile_ci(x, taus, reps=reps, seed=2)
    assert np.all(lo <= ours + 1e-12) and np.all(ours <= hi + 1e-12)
    step = 1.0 / x.size  # a profile value is a count of (run, game) scores over x.size
    np.testing.assert_allclose(lo, bands["m"][0], rtol=0, atol=2 * step + 1e-12)
    np.testing.assert_allclose(hi, bands["m"][1], rtol=0, atol=2 * step + 1e-12)
    assert np.any(bands["m"][1] - bands["m"][0] > step)  # the bands are not all trivial


def test_single_run_profile_is_fraction_of_games_above():
    """One run: rliable's run_score_deviation is the fraction of games above tau."""
    x = np.random.default_rng(5).normal(0.8, 1.0, size=(1, 20))
    taus = np.linspace(-2, 4, 61)
    expected = rl_library.score_distributions(x, taus)
    np.testing.assert_array_equal(metrics.performance_profile(x, taus), expected)
    assert metrics.performance_profile(x, [0.8])[0] == np.sum(x > 0.8) / 20
