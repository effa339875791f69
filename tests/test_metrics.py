"""Tests for byot_ray.reporting.metrics, references, paper_tables (SPEC.md section 2). Fast: numpy/scipy."""
import json
import math

import numpy as np
import pytest
from scipy.stats import trim_mean

from byot_ray.reporting import metrics as M, paper_tables as T, references as R


# --------------------------------------------------------------------------- sanity check
@pytest.mark.parametrize("column,paper_iqm_pct", [
    ("online_byot", 152.7), ("offline_byot", 369.5), ("ppo_expert", 639.2),
])
def test_paper_headline_iqm_reproduced(column, paper_iqm_pct):
    hns = {g: R.human_normalized(g, s) for g, s in R.paper_scores(column).items()}
    assert len(hns) == 40
    iqm_pct = 100.0 * M.aggregate(hns)["iqm"]
    assert abs(iqm_pct - paper_iqm_pct) <= 0.1, (column, iqm_pct)


def test_paper_hns_equals_manual_and_rliable_iqm():
    hns = R.paper_hns("online_byot")
    x = np.array(list(hns.values()))
    agg = M.aggregate(hns)
    assert agg["iqm"] == pytest.approx(trim_mean(x, 0.25))
    assert agg["median"] == pytest.approx(np.median(x))
    assert agg["mean"] == pytest.approx(x.mean())
    assert agg["capped_mean"] == pytest.approx(np.minimum(x, 1).mean())
    # 40 games: IQM = mean of sorted[10:30]
    assert agg["iqm"] == pytest.approx(np.sort(x)[10:30].mean())


def test_paper_scores_columns():
    assert R.paper_scores("human")["Amidar"] == 1719.0
    assert R.paper_scores("random")["Amidar"] == 5.8
    assert R.paper_scores("online_byot")["Zaxxon"] == 13910.4
    assert list(R.paper_scores("mgdt"))[:2] == ["Amidar", "Assault"]
    with pytest.raises(KeyError):
        R.paper_scores("not_a_method")


# --------------------------------------------------------------------------- normalisation
def test_human_normalized_hand_computed():
    # Breakout: human 30.5, random 1.7 -> (16.1 - 1.7) / 28.8 = 0.5
    assert R.human_normalized("Breakout", 16.1) == pytest.approx(0.5)
    assert R.human_normalized("Breakout", 1.7) == pytest.approx(0.0)
    assert R.human_normalized("Breakout", 30.5) == pytest.approx(1.0)
    # extra table game (Atari-18 outside Atari-40): Pong human 14.6, random -20.7
    assert R.human_normalized("Pong", 21.0) == pytest.approx((21.0 + 20.7) / 35.3)
    # negative human/random: DoubleDunk human -16.4, random -18.6
    assert R.human_normalized("DoubleDunk", -17.5) == pytest.approx(0.5)


def test_human_normalized_name_forms_and_unknown():
    ref = R.human_normalized("SpaceInvaders", 500.0)
    for name in ("space_invaders", "spaceinvaders", "ALE/SpaceInvaders-v5",
                 "SpaceInvadersNoFrameskip-v4"):
        assert R.human_normalized(name, 500.0) == ref
    with pytest.raises(KeyError) as e:
        R.human_normalized("Breakot", 1.0)
    assert "Breakout" in str(e.value)
    with pytest.raises(ValueError):  # also a ValueError
        R.human_normalized("NoSuchGameXYZ", 1.0)


def test_normalized_generic():
    assert M.normalized(5.0, 0.0, 10.0) == 0.5
    assert M.normalized(-1.0, -2.0, 2.0) == 0.25
    with pytest.raises(ValueError):
        M.normalized(1.0, 3.0, 3.0)


def test_expert_normalized_random_zero_expert_one():
    rnd = {"breakout": 0.52, "freeway": 0.12}
    exp = {"breakout": 30.0, "freeway": 60.0}
    for g in rnd:
        assert R.expert_normalized(g, rnd[g], rnd, exp) == pytest.approx(0.0)
        assert R.expert_normalized(g, exp[g], rnd, exp) == pytest.approx(1.0)
    assert R.expert_normalized("breakout", (0.52 + 30.0) / 2, rnd, exp) == pytest.approx(0.5)
    # minatar_reference()-style entries are accepted too
    rnd_d = {g: {"score": v, "std": 1.0} for g, v in rnd.items()}
    exp_d = {g: {"score": v} for g, v in exp.items()}
    assert R.expert_normalized("freeway", 60.0, rnd_d, exp_d) == pytest.approx(1.0)
    with pytest.raises(KeyError):
        R.expert_normalized("asterix", 1.0, rnd, exp)


# --------------------------------------------------------------------------- aggregates
def test_aggregate_hand_computed_8():
    # sorted: -0.5 0 0.2 0.4 0.6 1.0 2.0 10.0 ; trim 2 each side -> 0.2 0.4 0.6 1.0
    d = {f"g{i}": v for i, v in enumerate([0.4, 10.0, -0.5, 0.6, 2.0, 0.0, 1.0, 0.2])}
    a = M.aggregate(d)
    assert set(a) == {"iqm", "median", "mean", "capped_mean"}
    assert a["iqm"] == pytest.approx((0.2 + 0.4 + 0.6 + 1.0) / 4)       # 0.55
    assert a["median"] == pytest.approx((0.4 + 0.6) / 2)                 # 0.5
    assert a["mean"] == pytest.approx(13.7 / 8)                          # 1.7125
    # capped at 1: -0.5 0 0.2 0.4 0.6 1 1 1 -> 3.7 / 8
    assert a["capped_mean"] == pytest.approx(3.7 / 8)


def test_aggregate_hand_computed_4():
    a = M.aggregate({"a": 0.0, "b": 1.0, "c": 3.0, "d": 100.0})
    assert a["iqm"] == pytest.approx(2.0)        # cut 1 each side -> (1 + 3) / 2
    assert a["median"] == pytest.approx(2.0)
    assert a["mean"] == pytest.approx(26.0)
    assert a["capped_mean"] == pytest.approx(0.75)  # (0 + 1 + 1 + 1) / 4


@pytest.mark.parametrize("values,expected_iqm", [
    ([5.0, 1.0, 3.0], 3.0),                      # n=3: int(0.75)=0 cut -> plain mean
    ([1.0, 2.0, 3.0, 4.0, 100.0], 3.0),          # n=5: cut 1 each side -> (2+3+4)/3
    ([1.0, 2.0, 3.0, 4.0, 5.0, 100.0], 3.5),     # n=6: cut 1 -> (2+3+4+5)/4
    ([0, 1, 2, 3, 4, 5, 100.0], 3.0),            # n=7: cut 1 -> (1+2+3+4+5)/5
    (list(range(9)) + [1000.0], 4.5),            # n=10: cut 2 -> mean(2..7)
])
def test_iqm_trimming_matches_scipy(values, expected_iqm):
    d = {f"g{i}": float(v) for i, v in enumerate(values)}
    a = M.aggregate(d)
    assert a["iqm"] == pytest.approx(expected_iqm)
    assert a["iqm"] == pytest.approx(trim_mean(np.asarray(values, float), 0.25))


def test_aggregate_per_seed_matrix_follows_rliable():
    rng = np.random.default_rng(1)
    x = rng.normal(1.0, 1.0, size=(3, 7))
    d = {f"g{j}": list(x[:, j]) for j in range(7)}
    a = M.aggregate(d)
    assert a["iqm"] == pytest.approx(trim_mean(x, 0.25, axis=None))
    assert a["median"] == pytest.approx(np.median(x.mean(axis=0)))
    assert a["mean"] == pytest.approx(x.mean())
    assert a["capped_mean"] == pytest.approx(np.minimum(x, 1).mean())
    assert M.aggregate(x) == pytest.approx(a)


def test_aggregate_rejects_bad_input():
    with pytest.raises(ValueError):
        M.aggregate({})
    with pytest.raises(ValueError):
        M.aggregate({"a": 1.0, "b": float("nan")})
    with pytest.raises(ValueError):
        M.aggregate({"a": [1.0, 2.0], "b": [1.0]})


# --------------------------------------------------------------------------- bootstrap
def test_bootstrap_identical_seeds_collapses():
    row = np.linspace(-0.5, 3.0, 10)
    x = np.tile(row, (5, 1))
    for stat in ("iqm", "median", "mean", "capped_mean"):
        p, lo, hi = M.stratified_bootstrap_ci(x, stat, reps=200)
        assert p == pytest.approx(M.aggregate(row)[stat])
        assert lo == pytest.approx(p) and hi == pytest.approx(p)


def test_bootstrap_contains_point_and_deterministic():
    rng = np.random.default_rng(0)
    x = rng.normal(1.0, 0.8, size=(5, 40))
    for stat in ("iqm", "median", "mean", "capped_mean"):
        p, lo, hi = M.stratified_bootstrap_ci(x, stat, reps=500, seed=3)
        assert lo <= p <= hi and lo < hi
        assert M.stratified_bootstrap_ci(x, stat, reps=500, seed=3) == (p, lo, hi)
    assert M.stratified_bootstrap_ci(x, reps=500, seed=4) != M.stratified_bootstrap_ci(
        x, reps=500, seed=3)


def test_bootstrap_more_seeds_narrower():
    rng = np.random.default_rng(0)
    big = rng.normal(1.0, 1.0, size=(50, 20))
    _, lo3, hi3 = M.stratified_bootstrap_ci(big[:3], reps=1000)
    _, lo50, hi50 = M.stratified_bootstrap_ci(big, reps=1000)
    assert hi50 - lo50 < 0.6 * (hi3 - lo3)


def test_bootstrap_is_stratified_by_game():
    # each game's column must only ever be resampled from that game's own runs:
    # games have disjoint value ranges, so the per-game mean stays within its range
    x = np.stack([np.array([0.0, 1.0, 2.0]) + 10 * j for j in range(6)], axis=1)
    dist = M.bootstrap_distribution(x, lambda m: float(m[:, 2].mean()), reps=300)
    assert dist.min() >= 20.0 and dist.max() <= 22.0
    # vectorised IQM equals the scalar scipy computation on the same resample
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    v = M.bootstrap_distribution(x, "iqm", reps=50, seed=rng_a)
    s = M.bootstrap_distribution(x, lambda m: trim_mean(m, 0.25, axis=None), reps=50,
                                 seed=rng_b)
    np.testing.assert_allclose(v, s)


def test_bootstrap_callable_statistic_and_confidence():
    rng = np.random.default_rng(2)
    x = rng.normal(0.0, 1.0, size=(10, 5))
    p, lo, hi = M.stratified_bootstrap_ci(x, lambda m: float(np.max(m.mean(0))), reps=300)
    assert p == pytest.approx(np.max(x.mean(0)))
    _, lo50, hi50 = M.stratified_bootstrap_ci(x, reps=1000, confidence=0.5)
    _, lo95, hi95 = M.stratified_bootstrap_ci(x, reps=1000, confidence=0.95)
    assert lo95 <= lo50 <= hi50 <= hi95


def test_bootstrap_evaluates_the_statistic_once_per_chunk_of_replicates(monkeypatch):
    """What keeps a 2000-replicate interval cheap: the named statistic runs on all the
    replicates at once ([reps, runs, games]), one call per memory-bounded chunk, never once
    per replicate. Counted, not timed (a wall-clock bound fails on a busy machine)."""
    x = np.random.default_rng(0).normal(1.0, 1.0, size=(5, 40))
    expected = M.stratified_bootstrap_ci(x, "iqm", reps=2000)
    real, shapes = M.STATISTICS["iqm"], []

    def counted(m):
        shapes.append(np.shape(m))
        return real(m)

    monkeypatch.setitem(M.STATISTICS, "iqm", counted)
    assert M.stratified_bootstrap_ci(x, "iqm", reps=2000) == expected
    assert shapes == [(5, 40), (2000, 5, 40)]  # the point estimate, then every replicate in one call
    shapes.clear()
    M.bootstrap_distribution(x, "iqm", reps=50_000)  # 20,000 replicates of 5 x 40 fill a chunk
    assert shapes == [(20_000, 5, 40), (20_000, 5, 40), (10_000, 5, 40)]


def test_aggregate_with_ci():
    rng = np.random.default_rng(5)
    scores = {f"g{j}": list(rng.normal(1.0, 0.5, size=4)) for j in range(12)}
    out = M.aggregate_with_ci(scores, reps=300)
    point = M.aggregate(scores)
    assert set(out) == {"iqm", "median", "mean", "capped_mean"}
    for k, v in out.items():
        assert v["point"] == pytest.approx(point[k])
        lo, hi = v["ci"]
        assert lo <= v["point"] <= hi
    json.dumps(out)  # plain floats


# --------------------------------------------------------------------------- tables / refs
def test_paper_table_and_markdown():
    ours = {"Breakout": [400.0, 420.0], "pong": 20.0, "Amidar": 700.0}
    rows = T.paper_table(ours, "online_byot", R.human_normalized)
    assert [r["game"] for r in rows] == ["Amidar", "Breakout", "Pong"]
    br = rows[1]
    assert br["random"] == 1.7 and br["human"] == 30.5 and br["paper"] == 293.1
    assert br["ours"] == pytest.approx(410.0)
    assert br["paper_norm"] == pytest.approx((293.1 - 1.7) / 28.8)
    assert br["ours_norm"] == pytest.approx((410.0 - 1.7) / 28.8)
    assert rows[2]["paper"] is None and rows[2]["paper_norm"] is None
    md = T.format_paper_table(rows, "online BYOT (paper)", "ours")
    assert md.count("\n") >= 2 + len(rows) and "| Breakout | 1.7 | 30.5 | 293.1 |" in md
    assert "iqm" in md

    full = T.paper_table({}, "offline_byot", games=R.suite_games("atari40"))
    assert len(full) == 40 and all(r["ours"] is None for r in full)
    hns = {r["game"]: r["paper_norm"] for r in full}
    assert 100 * M.aggregate(hns)["iqm"] == pytest.approx(369.5, abs=0.1)


def test_paper_table_custom_normalizer():
    rnd, exp = {"breakout": 0.5}, {"breakout": 10.5}
    rows = T.paper_table({"breakout": 5.5}, "online_byot",
                         lambda g, s: R.expert_normalized(g, s, rnd, exp))
    assert rows[0]["ours_norm"] == pytest.approx(0.5)
    assert rows[0]["random"] == pytest.approx(0.5) and rows[0]["human"] == pytest.approx(10.5)


def test_suites():
    assert len(R.suite_games("atari40")) == 40
    assert len(R.suite_games("atari18")) == 18
    for g in R.suite_games("atari18") + R.suite_games("atari40"):
        R.human_random(g)  # every suite game has references
    assert R.suite_games("minatar5") == ["asterix", "breakout", "freeway", "seaquest",
                                         "space_invaders"]


def test_minatar_reference_file(tmp_path):
    assert R.minatar_reference(tmp_path / "missing.json") == {}
    p = tmp_path / "ref.json"
    p.write_text(json.dumps({"random": {"breakout": {"score": 0.5, "std": 0.7,
                                                     "episodes": 10}},
                             "expert": {"breakout": {"score": 20.5}}}))
    assert R.minatar_reference(p)["random"]["breakout"]["episodes"] == 10
    assert R.minatar_reference_scores("random", p) == {"breakout": 0.5}
    assert R.minatar_reference_scores("expert", p) == {"breakout": 20.5}
    assert R.minatar_expert_normalized("breakout", 10.5, p) == pytest.approx(0.5)


def test_minatar_expert_is_the_fixed_reference_where_it_exists(tmp_path, monkeypatch):
    """ENS divides by the fixed reference's greedy score (the mean over its seeds) where its
    table exists and covers the games; else by the stored experts. Known answers."""
    from byot_ray.reporting import scoring

    fixed = tmp_path / "minatar_ppo_reference.json"
    monkeypatch.setattr(R, "MINATAR_PPO_REFERENCE_JSON", fixed)
    stored = R.minatar_reference_scores("expert")
    assert R.minatar_expert(["breakout"]) == (stored, R.STORED_EXPERT_NAME)
    pts = lambda a, b: {"per_seed": [{"seed": 1000, "score": a, "stderr": 0.1},  # noqa: E731
                                     {"seed": 1001, "score": b, "stderr": 0.1}]}
    fixed.write_text(json.dumps({"games": {"breakout": {"greedy": pts(20.0, 30.0), "sampled": pts(1.0, 1.0)}}}))
    assert R.minatar_expert(["breakout"]) == ({"breakout": 25.0}, R.FIXED_REFERENCE_NAME)
    assert R.minatar_expert(["breakout", "asterix"])[1] == R.STORED_EXPERT_NAME  # it lacks a game
    rnd = R.minatar_reference_scores("random")["breakout"]
    ens = scoring.normalizer(["breakout"])
    assert ens("breakout", 25.0) == pytest.approx(1.0) and ens("breakout", rnd) == pytest.approx(0.0)
    assert ens("breakout", (25.0 + rnd) / 2) == pytest.approx(0.5)


def test_stored_minatar_random_reference():
    ref = R.minatar_reference()
    if not ref:
        pytest.skip("byot_ray/data/minatar_reference.json not generated yet")
    rnd = ref["random"]
    for g in R.suite_games("minatar5"):
        e = rnd[g]
        assert e["episodes"] >= 1000 and math.isfinite(e["score"]) and e["std"] >= 0


def test_reference_normalized_ci_known_answers():
    """Normalising by an uncertain reference: an exact reference (one seed, stderr 0) gives the
    interval of the exactly-normalised scores to the last digit; an uncertain one widens it; the
    point is the normalisation by the mean of the reference's seeds."""
    rng = np.random.default_rng(3)
    games = ["a", "b", "c", "d", "e"]
    raw = {g: list(rng.uniform(2, 8, size=4)) for g in games}
    low = {g: 1.0 for g in games}
    exact = {g: [(11.0, 0.0)] for g in games}
    normed = np.array([[(v - 1.0) / 10.0 for v in raw[g]] for g in games]).T
    assert M.reference_normalized_ci(raw, low, exact, seed=5) == pytest.approx(
        M.stratified_bootstrap_ci(normed, "iqm", seed=5), abs=0, rel=1e-12)
    # two seeds at 9 and 13: point at their mean, 11; a wider interval than the exact one
    two = {g: [(9.0, 0.5), (13.0, 0.5)] for g in games}
    p, lo, hi = M.reference_normalized_ci(raw, low, two, seed=5)
    p0, lo0, hi0 = M.stratified_bootstrap_ci(normed, "iqm", seed=5)
    assert p == pytest.approx(p0) and lo < lo0 and hi > hi0
    # runs that all score exactly the reference: the interval is the reference's alone,
    # 1 / (ref - 1) * 10 with ref ~ N(11, 1) over 5 games' IQM: about [0.87, 1.14] at most
    at_ref = {g: [11.0] * 3 for g in games}
    p, lo, hi = M.reference_normalized_ci(at_ref, low, {g: [(11.0, 1.0)] for g in games}, reps=4000)
    assert p == pytest.approx(1.0) and 0.8 < lo < 0.97 and 1.03 < hi < 1.2
    with pytest.raises(ValueError, match="not above random"):
        M.reference_normalized_ci(raw, low, {**exact, "c": [(0.5, 0.0)]})
    with pytest.raises(ValueError, match=r"\['e'\]"):
        M.reference_normalized_ci(raw, low, {g: exact[g] for g in games[:4]})


def test_difference_ci_known_answers():
    """The interval of a variant's aggregate minus its base's: a constant shift is exact, a
    variant drawn from the same scores spans 0, and one clearly better excludes it."""
    rng = np.random.default_rng(7)
    base = rng.uniform(0.2, 1.0, size=(3, 5))
    # every run shifted by 0.25: the IQM moves by exactly 0.25 (bootstraps differ, so only the point is exact)
    p, lo, hi = M.difference_ci(base + 0.25, base, seed=1)
    assert p == pytest.approx(0.25) and lo < 0.25 < hi
    # runs that agree exactly within each game: every replicate is the point itself
    flat = np.tile(rng.uniform(0.2, 1.0, size=(1, 5)), (3, 1))
    assert M.difference_ci(flat + 0.25, flat, seed=1) == pytest.approx((0.25, 0.25, 0.25))
    # the same scores against themselves: point 0, an interval around it
    p, lo, hi = M.difference_ci(base, base, seed=2)
    assert p == 0.0 and lo < 0.0 < hi
    # far better on every run: the whole interval is above 0; deterministic per seed
    assert M.difference_ci(base + 5.0, base, seed=3)[1] > 0
    assert M.difference_ci(base, base + 5.0, seed=3) == M.difference_ci(base, base + 5.0, seed=3)
    # run counts may differ; game counts may not
    M.difference_ci(base[:2], base)
    with pytest.raises(ValueError, match="same games"):
        M.difference_ci(base[:, :4], base)
