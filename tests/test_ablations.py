"""The paper's ablations on MinAtar-5 (benchmarks/learning_minatar.py's ablation methods and
byot_ray.reporting.ablations): each variant is the
ablated setting with exactly its own factor changed, runs on test seeds, refuses to pass a
changed setting off as its old runs, and the point-by-point table gives known answers."""

from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

from byot_ray.reporting import ablations as A

ROOT = Path(__file__).resolve().parent.parent
GAMES = ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]


def _bench():
    return load_script("benchmarks/learning_minatar.py", "learning_minatar")


def test_each_ablation_is_the_ablated_setting_with_one_factor_changed(tmp_path):
    bench = _bench()
    assert bench.ABLATED in bench.TEST_METHODS  # ablations change a setting chosen on dev seeds
    base = bench.METHOD_SPECS[bench.ABLATED]
    args = bench.parse_args(["--budget", "512"])
    want = bench.method_config(args, bench.ABLATED, 0, tmp_path)
    factors = {"ablation_resnet": {("model", "kind"): "minatar_resnet"},
               "ablation_shared_decoder": {("model", "kind"): "minatar_shared_decoder"},
               "ablation_one_hot": {("model", "game_conditioning"): True},
               "ablation_centroid": {("algo",): "centroid", ("distill", "stop_kl"): None}}
    assert {c.method for c in A.CLAIMS} == set(factors) == {m for m, s in bench.METHOD_SPECS.items() if s.ablates}
    for method, changes in factors.items():
        spec = bench.METHOD_SPECS[method]
        assert spec.ablates == bench.ABLATED and spec.overlays[0] == base.overlays[0]
        cfg = bench.method_config(args, method, 0, tmp_path)
        for path, value in changes.items():  # the factor is there...
            obj = cfg
            for part in path[:-1]:
                obj = getattr(obj, part)
            assert getattr(obj, path[-1]) == value, (method, path)
            ref = want
            for part in path[:-1]:
                ref = getattr(ref, part)
            setattr(obj, path[-1], getattr(ref, path[-1]))  # ...and undone, nothing else differs
        cfg.mlflow.run_name = want.mlflow.run_name
        assert cfg == want, method
    # they run on test seeds (nothing is chosen by them); the ablated setting's other variants do not
    bench.parse_args(["--seeds", "100", "--methods", bench.ABLATED, *factors])


def test_a_method_whose_overlays_changed_is_refused_by_name():
    bench = _bench()
    entry = {"method": bench.ABLATED, "seed": 100, "method_overrides": ["distill.steps=300"]}
    with pytest.raises(SystemExit, match=rf"{bench.ABLATED}.*new name"):
        bench.check_method(entry)
    same = {**entry, "method_overrides": list(bench.METHOD_SPECS[bench.ABLATED].overrides)}
    assert bench.check_method(same) is same
    older = {"method": bench.ABLATED, "seed": 0}  # from before units carried it: taken as it is
    assert bench.check_method(older) is older


def test_verdict_rule_known_answers():
    assert A.verdict("worse", -0.5, -0.01) == "agrees"
    assert A.verdict("worse", -0.5, 0.2).startswith("not resolved")
    assert A.verdict("worse", 0.01, 0.3).startswith("does not agree (the variant is better)")
    assert A.verdict("comparable", -0.1, 0.1) == "agrees"  # the margin's edges count
    assert A.verdict("comparable", -0.05, 0.12).startswith("not resolved")
    assert A.verdict("comparable", -0.3, -0.11).startswith("does not agree (the variant is worse)")
    assert A.verdict("comparable", 0.02, 0.05) == "agrees"
    assert A.verdict("comparable", 0.02, 0.3).startswith("does not agree (the variant is better)")
    with pytest.raises(ValueError, match="expect"):
        A.verdict("better", 0, 1)


def _summary(methods: dict[str, np.ndarray], fixed: bool):
    """A learning_minatar summary of raw per-seed scores ([seeds, games] each), random 0 on
    every game, the same-budget experts at 10 and the fixed reference at 20."""
    random = {g: 0.0 for g in GAMES}
    return {"games": GAMES, "random_scores": random, "expert_scores": {g: 10.0 for g in GAMES},
            "fixed_reference": {"scores": {g: 20.0 for g in GAMES}} if fixed else None, "seed_role": "test",
            "methods": {m: {"per_seed": {str(100 + i): {"per_game": dict(zip(GAMES, map(float, row)))}
                                         for i, row in enumerate(x)},
                            "mean_iteration_s": 2.0 * (1 + (m != "base"))} for m, x in methods.items()}}


def test_ablation_rows_and_table_known_answers():
    """Runs that agree within each game give an exact difference (every replicate the same):
    the variant 4 raw points below the setting on every game is -20 points of the fixed
    reference's 20 (-40 of the experts' 10); costs are read per variant against the setting."""
    params = {"base": 100, "ablation_resnet": 150, "ablation_centroid": 100}
    base = np.tile(np.array([[10.0, 12.0, 14.0, 16.0, 18.0]]), (3, 1))
    claims = [A.Claim("resnet", "ablation_resnet", "comparable", "ResNet is comparable"),
              A.Claim("centroid", "ablation_centroid", "worse", "the centroid is worse"),
              A.Claim("one_hot", "ablation_one_hot", "comparable", "not run")]
    s = _summary({"base": base, "ablation_resnet": base + 1.0, "ablation_centroid": base - 4.0}, fixed=True)
    rows = A.ablation_rows(s, "base", params, claims, reps=200)
    assert [r["claim"] for r in rows] == ["resnet", "centroid"]  # the one without runs is left out
    resnet, centroid = rows
    assert resnet["normalised_by"] == "fixed reference" and resnet["seeds"] == {"ablation_resnet": 3, "base": 3}
    assert resnet["difference"]["point"] == pytest.approx(0.05)
    assert resnet["difference"]["ci"] == pytest.approx([0.05, 0.05]) and resnet["verdict"] == "agrees"
    assert resnet["iqm"]["base"]["point"] == pytest.approx(np.mean([12, 14, 16]) / 20)
    assert centroid["difference"]["point"] == pytest.approx(-0.2) and centroid["verdict"] == "agrees"
    assert resnet["parameters"] == {"ablation_resnet": 150, "base": 100, "ratio": 1.5}
    assert resnet["iteration_s"] == {"ablation_resnet": 4.0, "base": 2.0, "ratio": 2.0, "source": "the units' mean"}
    md = A.markdown(rows).splitlines()
    assert md[0].startswith("| the paper's conclusion | variant vs setting, IQM (fixed reference)")
    assert md[2].split(" | ")[1:] == ["75.0% [75.0%, 75.0%] vs 70.0% [70.0%, 70.0%]", "+5.0 [+5.0, +5.0]",
                                      "agrees", "150 (1.50x)", "2.00x |"]
    assert md[-1] == "(3 test seeds per row; seconds per iteration: the units' mean.)" and md[-2] == ""  # not a table row
    # seconds per iteration timed side by side win over the units' own, where both the variant and the setting have them
    timed = A.ablation_rows(s, "base", params, claims, reps=200, iteration_s={"base": 3.0, "ablation_resnet": 7.5})
    assert timed[0]["iteration_s"] == {"ablation_resnet": 7.5, "base": 3.0, "ratio": 2.5, "source": "timed side by side"}
    assert timed[1]["iteration_s"]["source"] == "the units' mean"  # the centroid was not timed
    assert A.markdown(timed).splitlines()[-1] == (
        "(3 test seeds per row; seconds per iteration: the units' mean and timed side by side.)")
    # one run of either leaves the resampled interval a point: no verdict is read from it
    s1 = _summary({"base": base[:1], "ablation_resnet": base[:1] + 1.0, "ablation_centroid": base - 4.0}, fixed=True)
    one = A.ablation_rows(s1, "base", params, claims, reps=200)
    assert [r["verdict"] for r in one] == ["not resolved (one run: no interval over runs)"] * 2
    assert one[0]["difference"]["ci"] == pytest.approx([0.05, 0.05])
    # without the fixed reference, the same-budget experts normalise
    s = _summary({"base": base, "ablation_centroid": base - 4.0}, fixed=False)
    (row,) = A.ablation_rows(s, "base", params, claims, reps=200)
    assert row["normalised_by"] == "same-budget experts" and row["difference"]["point"] == pytest.approx(-0.4)
    assert A.ablation_rows(s, "missing", params, claims) == []


def test_each_ablation_is_drawn_in_a_colour_of_its_own():
    bench = _bench()
    shown = [bench.ABLATED, "ppo_experts", *(c.method for c in A.CLAIMS)]
    colors = [bench.METHOD_SPECS[m].color for m in shown]
    assert len(set(colors)) == len(colors), dict(zip(shown, colors))


def test_the_benchmark_counts_each_variants_parameters():
    """The costs column's counts: the models of each method's own config (shapes only)."""
    bench = _bench()
    args = bench.parse_args([])
    assert bench.parameters(args, bench.ABLATED) == bench.parameters(args, "ablation_centroid") == 330_551
    assert bench.parameters(args, "ablation_resnet") == 487_287
    assert bench.parameters(args, "ablation_shared_decoder") == 297_655
    assert bench.parameters(args, "ablation_one_hot") == 331_831  # + 5 one-hot inputs x 256


def test_the_benchmarks_ablations_block_has_a_row_per_ablation_method_asked():
    bench = _bench()
    base = np.tile(np.array([[10.0, 12.0, 14.0, 16.0, 18.0]]), (3, 1))
    s = _summary({bench.ABLATED: base, "ablation_resnet": base + 1.0}, fixed=True)
    block = bench.ablations(s, bench.parse_args(["--methods", bench.ABLATED, "ablation_resnet"]))
    assert block["base"] == bench.ABLATED and block["rule"] == A.RULE and block["margin"] == A.MARGIN
    (row,) = block["rows"]
    assert row["variant"] == "ablation_resnet" and row["difference"]["point"] == pytest.approx(0.05)
    assert row["parameters"] == {"ablation_resnet": 487_287, bench.ABLATED: 330_551, "ratio": 487_287 / 330_551}
