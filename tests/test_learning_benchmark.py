"""benchmarks/learning_minatar.py end to end at a tiny budget (smoke config, BYOT and the
single-game experts, one seed): the JSON layout, the PNG, and the resume cache."""

import importlib.util
import json
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
AGG_KEYS = {"iqm", "iqm_ci", "median", "mean", "capped_mean", "per_game", "per_game_ens", "per_seed", "wall_s"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GAMES = "games=[breakout, space_invaders]"  # two of the five: half the actors, within the time limit


def _load_script():
    spec = importlib.util.spec_from_file_location("learning_minatar", ROOT / "benchmarks" / "learning_minatar.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _argv(tmp_path, *extra):
    return ["--config", "configs/smoke.yaml", "--methods", "byot", "ppo_experts", "--seeds", "1",
            "--budget", "512", "--eval-every", "1", "--eval-episodes", "4", "--final-episodes", "8", "--no-progress",
            "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out.json"),
            "--plot", str(tmp_path / "out.png"), "--snapshot", str(tmp_path / "snapshot.json"),
            "--set", "runtime.num_cpus=2", GAMES, *extra]


def test_learning_benchmark_layout_plot_and_resume_cache(tmp_path, monkeypatch, one_ray):
    bench = _load_script()
    t0 = time.perf_counter()
    first = bench.main(_argv(tmp_path, "--write-snapshot"))
    first_s = time.perf_counter() - t0

    data = json.loads((tmp_path / "out.json").read_text())
    assert data == json.loads(json.dumps(first))  # what main returns is what it wrote
    assert data["budget_per_game"] == 512 and data["seeds"] == 1
    assert data["command"].startswith("python benchmarks/learning_minatar.py --config configs/smoke.yaml")
    assert "cores" in data["machine"]
    assert data["expert_reference"] in ("same_run", "stored")
    assert data["env_steps_per_game"] == 512 and data["iterations"] == 2  # 2 x (2 x 16 x 8)
    games = data["games"]
    assert games == ["breakout", "space_invaders"]
    assert set(data["methods"]) == {"byot", "ppo_experts"}
    for name, m in data["methods"].items():
        assert AGG_KEYS <= set(m), (name, AGG_KEYS - set(m))
        lo, hi = m["iqm_ci"]
        assert lo == pytest.approx(m["iqm"]) and hi == pytest.approx(m["iqm"])  # 1 seed: no spread
        assert set(m["per_game"]) == set(m["per_game_ens"]) == set(games)
        assert set(m["per_seed"]) == {"0"} and m["wall_s"] > 0
        for g in games:  # ENS of the mean score against the references the JSON names
            r, e = data["random_scores"][g], data["expert_scores"][g]
            assert m["per_game_ens"][g] == pytest.approx((m["per_game"][g] - r) / (e - r))
            assert m["curves"]["eval_score"][g]["steps"] == [256, 512]
    if data["expert_reference"] == "same_run":  # experts against themselves
        for g in set(games) - set(data["expert_reference_fallback_games"]):
            assert data["methods"]["ppo_experts"]["per_game_ens"][g] == pytest.approx(1.0)
    assert set(data["training_vs_experts"]["methods"]) == {"byot"}
    assert set(data["training_vs_experts"]["methods"]["byot"]) == set(games)
    kl = data["diagnostics"]["byot"]["kl"]
    assert kl["steps"] == [256, 512] and len(kl["before_mean"]) == len(kl["after_mean"]) == 2

    png = (tmp_path / "out.png").read_bytes()
    assert png[:8] == PNG_MAGIC and len(png) > 10_000
    cache = json.loads((tmp_path / "work" / "partial.json").read_text())
    assert set(cache["entries"]) == {"byot/seed0", "ppo_experts/seed0"}
    assert data["unit_machines"] == {m: {"0": bench.machine()} for m in ("byot", "ppo_experts")}  # where each trained
    # the results use each final policy played again for 8 games per game; known answer: played
    # for the run's own 4, the same seeds give exactly the run's logged final scores
    assert data["final_eval_episodes"] == 8 and data["final_eval_missing"] == []
    for key, e in cache["entries"].items():
        method = key.split("/")[0]
        assert {g: v["episodes"] for g, v in e["final_eval"]["per_game"].items()} == {g: 8 for g in games}
        assert data["methods"][method]["per_game"] == {g: e["final_eval"]["per_game"][g]["score"] for g in games}
        again = bench.final_evaluation(e, 4)["per_game"]
        assert {g: v["score"] for g, v in again.items()} == e["final"], key
    # benchmarks/greedy_gap.py on the same runs: its greedy games at 4 are the runs' logged
    # finals, its sampled ones as many, and its ENS is the definition's
    spec = importlib.util.spec_from_file_location("greedy_gap", ROOT / "benchmarks" / "greedy_gap.py")
    gap_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gap_mod)
    gap_run = gap_mod.main(["--learning-work", str(tmp_path / "work"), "--methods", "byot", "--seeds", "0",
                            "--episodes", "4", "--out", str(tmp_path / "gap.json")])
    gap = gap_run["learning"]
    for method in ("byot", "ppo_experts"):
        played = gap["played"][method]["0"]
        assert {g: played[g]["greedy"]["score"] for g in games} == cache["entries"][f"{method}/seed0"]["final"]
        assert all(played[g]["sampled"]["episodes"] == 4 for g in games)
    for mode, summary in gap["summary"].items():
        expert = summary["expert_reference"]
        for g in set(games) - set(summary["games_without_ens"]):
            r = data["random_scores"][g]
            want = (gap["played"]["byot"]["0"][g][mode]["score"] - r) / (expert[g] - r)
            assert summary["methods"]["byot"]["per_game_ens"][g] == pytest.approx(want)
    # on a machine without the run folders (a fresh one: --out is committed, the work is not),
    # the units already in --out are kept as played, and nothing is played again
    monkeypatch.setattr(gap_mod, "play", lambda *a, **k: pytest.fail("a unit in --out was played again"))
    elsewhere = gap_mod.main(["--learning-work", str(tmp_path / "no_work"), "--methods", "byot", "--seeds", "0",
                              "--episodes", "4", "--out", str(tmp_path / "gap.json")])
    assert elsewhere["learning"] == json.loads(json.dumps(gap)) and elsewhere["earlier_commands"] == [gap_run["command"]]
    assert (tmp_path / "work" / "mlflow.db").exists()

    # a second invocation trains nothing: every pair is a cache hit
    import byot_ray.algorithms.loop

    def no_training(*a, **k):
        raise AssertionError("a finished (method, seed) was trained again")

    monkeypatch.setattr(byot_ray.algorithms.loop, "train", no_training)
    t0 = time.perf_counter()
    second = bench.main(_argv(tmp_path))
    second_s = time.perf_counter() - t0
    assert second_s < min(15.0, first_s / 3), (first_s, second_s)
    for name in first["methods"]:
        a, b = first["methods"][name], second["methods"][name]
        assert {k: a[k] for k in AGG_KEYS} == {k: b[k] for k in AGG_KEYS}
    assert json.loads((tmp_path / "work" / "partial.json").read_text()) == cache

    # another machine: no work cache, only the committed snapshot -> still nothing trained
    (tmp_path / "work" / "partial.json").unlink()
    moved = bench.main(_argv(tmp_path))
    assert moved["methods"]["byot"]["iqm"] == first["methods"]["byot"]["iqm"]
    assert json.loads((tmp_path / "snapshot.json").read_text())["entries"] == cache["entries"]

    # --from-cache re-renders without touching the runs
    (tmp_path / "out.png").unlink()
    third = bench.main(_argv(tmp_path, "--from-cache"))
    assert (tmp_path / "out.png").read_bytes()[:8] == PNG_MAGIC
    assert third["methods"]["byot"]["iqm"] == first["methods"]["byot"]["iqm"]

    # --report: the report of the benchmark's runs, ENS against its own ppo_experts runs,
    # equal to the JSON's same-run ENS
    import csv

    bench.main(_argv(tmp_path, "--from-cache", "--report", str(tmp_path / "report")))
    with open(tmp_path / "report" / "per_game.csv", newline="") as f:
        rows = {r["game"]: r for r in csv.DictReader(f)}
    if third["expert_reference"] == "same_run":
        for g in set(games) - set(third["expert_reference_fallback_games"]):
            assert float(rows[g]["byot-seed0 ens"]) == pytest.approx(third["methods"]["byot"]["per_game_ens"][g])
            assert float(rows[g]["PPO expert (ours)"]) == pytest.approx(third["expert_scores"][g])
    assert (tmp_path / "report" / "aggregates.png").read_bytes()[:8] == PNG_MAGIC

    table = bench.markdown_table(third)
    rows = table.splitlines()
    assert rows[0].startswith("| method | IQM ENS") and "breakout" in rows[0]
    assert rows[2].startswith("| BYOT (paper: N_D = 100 steps) |") and f"{100 * third['methods']['byot']['iqm']:.1f}%" in rows[2]
    assert len(rows) == 2 + len(third["methods"]) + 1  # header, rule, methods, random


def test_variant_is_its_algo_plus_its_overrides(tmp_path):
    """byot_keep_adam runs BYOT with each teacher's Adam kept across spawns; nothing else differs.
    The other variants are valid configs of their algo."""
    from byot_ray.config import load_config

    bench = _load_script()
    args = bench.parse_args(["--config", "configs/smoke.yaml", "--budget", "512"])
    base = load_config(ROOT / "configs/smoke.yaml", bench.overrides(args, "byot", 0, tmp_path))
    variant = load_config(ROOT / "configs/smoke.yaml", bench.overrides(args, "byot_keep_adam", 0, tmp_path))
    assert variant.algo == "byot" and variant.finetune.keep_optimizer_state
    assert not base.finetune.keep_optimizer_state
    variant.finetune.keep_optimizer_state = False
    variant.mlflow.run_name = base.mlflow.run_name
    assert variant == base
    for name in bench.METHODS:
        cfg = load_config(ROOT / "configs/smoke.yaml", bench.overrides(args, name, 0, tmp_path))
        assert cfg.algo == bench.METHOD_SPECS[name].algo
    epochs = load_config(ROOT / "configs/smoke.yaml", bench.overrides(args, "byot_epochs", 0, tmp_path))
    assert (epochs.distill.steps, epochs.distill.epochs) == (None, 100)
    # the N_F probe halves the steps of an iteration: twice the distillation rounds per budget
    from byot_ray.algorithms import steps_per_iteration

    nf5 = load_config(ROOT / "configs/minatar5.yaml", bench.overrides(args, "byot_nf5", 0, tmp_path))
    full = load_config(ROOT / "configs/minatar5.yaml", bench.overrides(args, "byot", 0, tmp_path))
    assert nf5.finetune.updates == 5 and steps_per_iteration(nf5) * 2 == steps_per_iteration(full)


def test_training_vs_experts_known_answer():
    """The last 3 logged training returns, averaged per seed then over seeds, on the
    experts' training scale; BYOT's KL left after distilling beside it."""
    bench = _load_script()
    hist = lambda *vals: [[256 * (i + 1), v] for i, v in enumerate(vals)]  # noqa: E731
    byot = [{"history": {"train/return/g": hist(0.0, 3.0, 3.0, 3.0), "distill/kl/g": hist(9.0, 0.02, 0.02, 0.02)}},
            {"history": {"train/return/g": hist(0.0, 5.0, 5.0, 5.0), "distill/kl/g": hist(9.0, 0.04, 0.04, 0.04)}}]
    mt = [{"history": {"train/return/g": hist(7.0, 1.0, 2.0, 3.0)}}]
    experts = [{"history": {"train/return/g": hist(0.0, 9.0, 9.0, 9.0)}},
               {"history": {"train/return/g": hist(0.0, 11.0, 11.0, 11.0)}}]
    rows = bench.training_vs_experts(byot, experts, ["g"], {"g": 2.0})["g"]
    assert rows["train_return"] == pytest.approx(4.0) and rows["expert_train_return"] == pytest.approx(10.0)
    assert rows["train_ens"] == pytest.approx((4.0 - 2.0) / (10.0 - 2.0))
    assert rows["distill_kl"] == pytest.approx(0.03)
    rows = bench.training_vs_experts(mt, experts, ["g"], {"g": 2.0})["g"]  # the first step (7.0) is not late
    assert rows["train_return"] == pytest.approx(2.0) and "distill_kl" not in rows
    rows = bench.training_vs_experts(mt, experts, ["g"], {"g": 12.0})["g"]  # experts not above random
    assert rows["train_ens"] is None
