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
    return ["--config", "configs/smoke.yaml", "--methods", "byot", "ppo_experts", "--seeds", "0",
            "--budget", "512", "--eval-every", "1", "--eval-episodes", "4", "--final-episodes", "8", "--no-progress",
            "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out.json"),
            "--plot", str(tmp_path / "out.png"), "--snapshot", str(tmp_path / "snapshot.json"),
            "--runs", str(tmp_path / "runs.json"),
            "--reference", str(tmp_path / "no_fixed_reference.json"),  # the same-budget experts normalise
            "--set", "runtime.num_cpus=2", GAMES, *extra]


def test_learning_benchmark_layout_plot_and_resume_cache(tmp_path, monkeypatch, one_ray):
    bench = _load_script()
    t0 = time.perf_counter()
    first_whole = bench.main(_argv(tmp_path, "--write-snapshot"))
    first = first_whole["dev"]
    first_s = time.perf_counter() - t0

    whole = json.loads((tmp_path / "out.json").read_text())
    assert whole == json.loads(json.dumps(first_whole))  # what main returns is what it wrote
    assert whole["seeds"] == {"dev": [0], "test": []} and whole["reported"] == "dev" and whole["test"] is None
    assert whole["protocol"]["dev_seeds"] == [0, 1, 2] and whole["protocol"]["test_seeds"] == [100, 101, 102, 103, 104]
    data = whole["dev"]
    assert data["budget_per_game"] == 512 and data["seeds"] == [0] and data["seed_role"] == "dev"
    assert data["command"].startswith("python benchmarks/learning_minatar.py --config configs/smoke.yaml")
    assert "cores" in data["machine"]
    # the ledger: both settings tried, on their dev seed, with the score the table has
    rows = {r["method"]: r for r in whole["ledger"] if r["source"] == "cache"}
    assert set(rows) == {"byot", "ppo_experts"}
    assert all(r["dev_seeds"] == [0] and r["budget_per_game"] == 512 and r["games_per_game"] == [8]
               for r in rows.values())
    assert rows["byot"]["dev_score"]["per_game"] == pytest.approx(data["methods"]["byot"]["per_game"])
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
    ds = data["diagnostics"]["byot"]["distill_steps"]  # a fixed N_D (smoke: 4): every phase distils as long
    assert ds["steps"] == [256, 512] and ds["phases"] == 2 and ds["fewest"] == ds["most"] == ds["mean"][0]

    png = (tmp_path / "out.png").read_bytes()
    assert png[:8] == PNG_MAGIC and len(png) > 10_000
    cache = json.loads((tmp_path / "work" / "partial.json").read_text())
    dg = bench.digest(bench.settings(bench.parse_args(_argv(tmp_path))))
    assert set(cache["entries"]) == {f"byot/seed0@{dg}", f"ppo_experts/seed0@{dg}"}
    assert data["unit_machines"] == {m: {"0": bench.machine()} for m in ("byot", "ppo_experts")}  # where each trained
    # the results use each final policy played again for 8 games per game; known answer: played
    # for the run's own 4, the same seeds give exactly the run's logged final scores
    assert data["final_eval_episodes"] == 8 and data["final_eval_missing"] == []
    for key, e in cache["entries"].items():
        method = e["method"]
        assert {g: v["episodes"] for g, v in e["final_eval"]["per_game"].items()} == {g: 8 for g in games}
        assert data["methods"][method]["per_game"] == {g: e["final_eval"]["per_game"][g]["score"] for g in games}
        assert {g: v["episodes"] for g, v in e["final_eval"]["sampled"].items()} == {g: 8 for g in games}
        assert data["methods"][method]["per_game_sampled"] == {g: e["final_eval"]["sampled"][g]["score"] for g in games}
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
        assert {g: played[g]["greedy"]["score"] for g in games} == cache["entries"][f"{method}/seed0@{dg}"]["final"]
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
    second = bench.main(_argv(tmp_path))["dev"]
    second_s = time.perf_counter() - t0
    assert second_s < min(15.0, first_s / 3), (first_s, second_s)
    for name in first["methods"]:
        a, b = first["methods"][name], second["methods"][name]
        assert {k: a[k] for k in AGG_KEYS} == {k: b[k] for k in AGG_KEYS}
    assert json.loads((tmp_path / "work" / "partial.json").read_text()) == cache

    # another machine: no work cache, only the committed snapshot -> still nothing trained
    (tmp_path / "work" / "partial.json").unlink()
    moved = bench.main(_argv(tmp_path))["dev"]
    assert moved["methods"]["byot"]["iqm"] == first["methods"]["byot"]["iqm"]
    assert json.loads((tmp_path / "snapshot.json").read_text())["entries"] == cache["entries"]

    # --from-cache re-renders without touching the runs
    (tmp_path / "out.png").unlink()
    third = bench.main(_argv(tmp_path, "--from-cache"))["dev"]
    assert (tmp_path / "out.png").read_bytes()[:8] == PNG_MAGIC
    assert third["methods"]["byot"]["iqm"] == first["methods"]["byot"]["iqm"]

    # --report: the report of the benchmark's runs from their MLflow store, ENS against its own
    # ppo_experts runs, each run scored by its final replay (logged into the run when played):
    # known answer, the ENS of the replays' scores, which is the JSON's same-run ENS on every
    # game where the experts beat random (elsewhere the JSON falls back to the stored expert)
    import csv

    from byot_ray.reporting import analysis
    from byot_ray.reporting.references import minatar_reference_scores

    replay = {m: third["methods"][m]["per_game"] for m in ("byot", "ppo_experts")}
    for e in cache["entries"].values():
        run = analysis.load_run(e["tracking_uri"], e["mlflow_run_id"])
        assert run.scored_by == "final" and run.metrics["final/episodes"] == 8
        assert {g: run.score(g) for g in games} == pytest.approx(replay[e["method"]])
    bench.main(_argv(tmp_path, "--from-cache", "--report", str(tmp_path / "report")))
    with open(tmp_path / "report" / "per_game.csv", newline="") as f:
        rows = {r["game"]: r for r in csv.DictReader(f)}
    random = minatar_reference_scores("random")
    for g in games:
        assert float(rows[g]["PPO expert (ours)"]) == pytest.approx(replay["ppo_experts"][g])
        assert float(rows[g][f"byot-seed0-{dg} score"]) == pytest.approx(replay["byot"][g])
        if replay["ppo_experts"][g] != random[g]:
            want = (replay["byot"][g] - random[g]) / (replay["ppo_experts"][g] - random[g])
            assert float(rows[g][f"byot-seed0-{dg} ens"]) == pytest.approx(want)
        if g not in third["expert_reference_fallback_games"]:
            assert float(rows[g][f"byot-seed0-{dg} ens"]) == pytest.approx(third["methods"]["byot"]["per_game_ens"][g])
    assert (tmp_path / "report" / "aggregates.png").read_bytes()[:8] == PNG_MAGIC
    # another machine: its MLflow store lacks the runs; --write-snapshot committed each unit's run
    # as a bundle beside the snapshot, and --report imports them into this store: the same report
    assert set(json.loads((tmp_path / "runs.json").read_text())["runs"]) == set(cache["entries"])
    (tmp_path / "work" / "mlflow.db").rename(tmp_path / "elsewhere.db")
    bench.main(_argv(tmp_path, "--from-cache", "--report", str(tmp_path / "report2")))
    for name in ("per_game.csv", "per_game.md"):
        assert (tmp_path / "report2" / name).read_text() == (tmp_path / "report" / name).read_text(), name

    # --reproduce on a machine that lost the runs: byot trained again reproduces its stored unit bit
    # for bit, and its re-run's MLflow run becomes the unit's bundle
    import copy

    key = f"byot/seed0@{dg}"
    monkeypatch.undo()  # training allowed again
    bench.main(_argv(tmp_path, "--reproduce", "--write-snapshot", "--methods", "byot"))
    snap = json.loads((tmp_path / "snapshot.json").read_text())["entries"]
    (rerun,) = snap[key]["reproduced"]
    assert {k: v for k, v in snap[key].items() if k != "reproduced"} == cache["entries"][key]
    bundle = json.loads((tmp_path / "runs.json").read_text())["runs"][key]
    assert bundle["run_id"] == rerun["mlflow_run_id"] != cache["entries"][key]["mlflow_run_id"]
    # a re-run that differs (in place of a second training: the stored unit with one training
    # return changed) is refused, naming the field, and the snapshot is left as it was
    differing = copy.deepcopy(cache["entries"][key])
    differing["tracking_uri"] = f"sqlite:///{tmp_path / 'elsewhere.db'}"  # where its run went
    differing["final_train_return"]["breakout"] += 1.0
    monkeypatch.setattr(bench, "run_one", lambda *a, **k: copy.deepcopy(differing))
    before = (tmp_path / "snapshot.json").read_text()
    with pytest.raises(SystemExit, match=r"did not reproduce.*final_train_return\.breakout: stored"):
        bench.main(_argv(tmp_path, "--reproduce", "--write-snapshot", "--methods", "byot"))
    assert (tmp_path / "snapshot.json").read_text() == before

    table = bench.markdown_table(third)
    rows = table.splitlines()
    assert rows[0].startswith("| method (dev seeds 0) | IQM ENS") and "breakout" in rows[0]
    assert rows[2].startswith("| BYOT (paper: N_D = 100 steps) |") and f"{100 * third['methods']['byot']['iqm']:.1f}%" in rows[2]
    assert len(rows) == 2 + len(third["methods"]) + 1  # header, rule, methods, random


def test_variant_is_its_algo_plus_its_overrides(tmp_path):
    """byot_keep_adam runs BYOT with each teacher's Adam kept across spawns; nothing else differs.
    The other variants are valid configs of their algo."""
    bench = _load_script()
    args = bench.parse_args(["--config", "configs/smoke.yaml", "--budget", "512"])
    base = bench.method_config(args, "byot", 0, tmp_path)
    variant = bench.method_config(args, "byot_keep_adam", 0, tmp_path)
    assert variant.algo == "byot" and variant.finetune.keep_optimizer_state
    assert not base.finetune.keep_optimizer_state
    variant.finetune.keep_optimizer_state = False
    variant.mlflow.run_name = base.mlflow.run_name
    assert variant == base
    for name in bench.METHODS:
        cfg = bench.method_config(args, name, 0, tmp_path)
        assert cfg.algo == bench.METHOD_SPECS[name].algo
    epochs = bench.method_config(args, "byot_epochs", 0, tmp_path)
    assert (epochs.distill.steps, epochs.distill.epochs) == (None, 100)
    # the N_F probe halves the steps of an iteration: twice the distillation rounds per budget
    from byot_ray.algorithms import steps_per_iteration

    full_args = bench.parse_args(["--budget", "512"])  # configs/minatar5.yaml
    nf5 = bench.method_config(full_args, "byot_nf5", 0, tmp_path)
    full = bench.method_config(full_args, "byot", 0, tmp_path)
    assert nf5.finetune.updates == 5 and steps_per_iteration(nf5) * 2 == steps_per_iteration(full)


#: What each method ran as before its overlay file existed (algo and overrides, as the ledger
#: of the committed results lists them): the committed units ran these, so the overlays must
#: say the same.
RAN_AS = {
    "byot": ("byot", ()), "byot_nd300": ("byot", ("distill.steps=300",)),
    "byot_epochs": ("byot", ("distill.steps=null", "distill.epochs=100")),
    "byot_stop_kl": ("byot", ("distill.steps=1000", "distill.stop_kl=0.002")),
    "byot_keep_adam": ("byot", ("finetune.keep_optimizer_state=true",)),
    "byot_nd300_keep_adam": ("byot", ("distill.steps=300", "finetune.keep_optimizer_state=true")),
    "byot_stop_kl_keep_adam": ("byot", ("distill.steps=1000", "distill.stop_kl=0.0005",
                                        "finetune.keep_optimizer_state=true")),
    "byot_nf5": ("byot", ("finetune.updates=5",)), "byot_bf16": ("byot", ("model.precision=bf16",)),
    "byot_nd300_bf16": ("byot", ("distill.steps=300", "model.precision=bf16")),
    "multitask_ppo": ("multitask_ppo", ()), "multitask_ppo_sum": ("multitask_ppo", ("finetune.multigame_clip=sum",)),
    "multitask_ppo_lr2e3": ("multitask_ppo", ("finetune.lr=0.002",)),  # its dev units ran as multitask_ppo + this
    "pcgrad_lr2e3": ("pcgrad", ("finetune.lr=0.002",)),  # its dev units ran as pcgrad + this
    "pcgrad": ("pcgrad", ()), "pcgrad_sum": ("pcgrad", ("finetune.multigame_clip=sum",)),
    "centroid": ("centroid", ()), "ppo_experts": ("ppo_experts", ()),
}


def test_method_overlays_are_what_the_committed_units_ran_with(tmp_path):
    """Every method's overlay (configs/methods/<method>.yaml) lists the overrides its units ran
    with, and gives the same config as those overrides on the command line; every method of
    the committed snapshot has its overlay."""
    from byot_ray.config import load_config

    bench = _load_script()
    own = [m for m in bench.METHODS if not bench.METHOD_SPECS[m].ablates]  # ablations: tests/test_ablations.py
    assert set(own) == set(RAN_AS) and own == list(bench.METHOD_STYLE)
    args = bench.parse_args(["--budget", "512"])
    for name, (algo, overrides) in RAN_AS.items():
        spec = bench.METHOD_SPECS[name]
        assert (spec.algo, spec.overrides) == (algo, overrides), name
        old = load_config(ROOT / "configs/minatar5.yaml", [f"algo={algo}", *overrides,
                                                           *bench.overrides(args, name, 0, tmp_path)])
        assert bench.method_config(args, name, 0, tmp_path) == old, name
    snapshot = json.loads((ROOT / "benchmarks/results/learning_minatar.cache.json").read_text())
    assert {e["method"] for e in snapshot["entries"].values()} <= set(bench.METHODS)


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


def test_seeds_are_a_list_with_dev_and_test_roles(tmp_path):
    """--seeds takes a list; a seed is dev (choosing) or test (reporting), nothing else; test
    seeds run only the settings chosen on dev seeds."""
    bench = _load_script()
    assert bench.parse_args([]).seeds == [0, 1, 2]
    assert bench.parse_args(["--seeds", "2", "0", "2"]).seeds == [2, 0]  # unique, in order
    a = bench.parse_args(["--seeds", "100", "101", "102", "--methods", "byot", "ppo_experts"])
    assert [bench.seed_role(s) for s in a.seeds] == ["test"] * 3
    assert bench.parse_args(["--seeds", "100"]).methods == list(bench.TEST_METHODS)  # the chosen, by default
    assert "byot_nd300" in bench.parse_args(["--seeds", "0"]).methods  # every non-ablation setting on dev seeds
    assert not any(m.startswith("ablation_") for m in bench.parse_args([]).methods)
    with pytest.raises(SystemExit):
        bench.parse_args(["--seeds", "7"])  # neither dev nor test
    with pytest.raises(SystemExit):
        bench.parse_args(["--seeds", "100", "--methods", "byot_nd300"])  # not chosen: refused on test seeds
    bench.parse_args(["--seeds", "0", "--methods", "byot_nd300"])  # any setting on dev seeds
    with pytest.raises(SystemExit):  # a chosen method with an untried change is not what was chosen
        bench.parse_args(["--seeds", "100", "--methods", "byot", "--set", "finetune.lr=2e-3"])
    bench.parse_args(["--seeds", "100", "--methods", "byot", "--set", "runtime.num_cpus=2"])  # where it runs
    bench.parse_args(["--seeds", "0", "--methods", "byot", "--set", "finetune.lr=2e-3"])


def _unit(method, seed, final, want, episodes=256, tmp_path=Path('.')):
    return {"method": method, "seed": seed, "settings": want, "final": {g: -1.0 for g in final},
            "final_eval": {"episodes": episodes, "per_game": {g: {"score": v} for g, v in final.items()}},
            "games": list(final), "history": {}, "wall_s": 1.0, "resumed": False, "sum_iteration_s": 1.0,
            "iterations": 2, "env_steps_per_game": 512, "steps_per_iteration": 256, "mlflow_run_id": "r",
            "run_dir": str(tmp_path), "machine": "m"}


def test_ledger_and_tables_known_answer(tmp_path, monkeypatch):
    """Two settings of one method on dev seeds and the chosen one on a test seed, in one cache:
    the ledger lists both dev settings (never the test unit), each with its dev seeds and the
    IQM of its scores normalised by the stored expert; the test table is the test seed's alone."""
    from byot_ray.reporting.references import minatar_reference_scores

    bench = _load_script()
    monkeypatch.setattr(bench, "EARLIER_STUDIES", ())
    rnd, exp = minatar_reference_scores("random"), minatar_reference_scores("expert")
    games = sorted(rnd)
    at = lambda f: {g: rnd[g] + f * (exp[g] - rnd[g]) for g in games}  # noqa: E731  score at normalised f
    a = bench.parse_args(["--budget", "512"])
    b = bench.parse_args(["--budget", "512", "--set", "ppo.clip=0.3"])
    wa, wb = bench.settings(a), bench.settings(b)
    units = [_unit("byot", 0, at(0.5), wa), _unit("byot", 1, at(0.7), wa),
             _unit("byot", 0, at(0.9), wb), _unit("byot", 100, at(2.0), wa)]
    cache = {"version": bench.CACHE_VERSION,
             "entries": {bench.cache_key(u["method"], u["seed"], u["settings"]): u for u in units}}
    assert len(cache["entries"]) == 4  # settings side by side, not replacing each other
    rows = bench.ledger(cache)
    assert [(r["setting"], r["dev_seeds"]) for r in rows] == sorted(
        [(bench.digest(wa), [0, 1]), (bench.digest(wb), [0])])
    by = {r["setting"]: r for r in rows}
    assert by[bench.digest(wa)]["dev_score"]["iqm"] == pytest.approx(0.6)  # mean of 0.5 and 0.7 on every game
    assert by[bench.digest(wb)]["dev_score"]["iqm"] == pytest.approx(0.9)
    assert by[bench.digest(wb)]["overrides"] == ["ppo.clip=0.3"]
    assert by[bench.digest(wa)]["dev_score"]["per_game"] == pytest.approx(
        {g: (at(0.5)[g] + at(0.7)[g]) / 2 for g in games})
    # the dev table sees seeds 0 and 1, the test table only seed 100
    t = bench.parse_args(["--budget", "512", "--seeds", "0", "1", "100", "--methods", "byot"])
    dev = bench.summarize(cache, t, "cmd", [0, 1])
    test = bench.summarize(cache, t, "cmd", [100])
    assert dev["seed_role"] == "dev" and dev["methods"]["byot"]["seeds_done"] == [0, 1]
    assert test["seed_role"] == "test" and test["methods"]["byot"]["per_game"] == pytest.approx(at(2.0))
    assert bench.summarize(cache, t, "cmd", [101]) is None
    assert dev["methods"]["byot"]["per_game_sampled"] is None  # these units were not played sampling
    for u, f in zip(units[:2], (0.2, 0.4)):
        u["final_eval"]["sampled"] = {g: {"score": v} for g, v in at(f).items()}
    sampled = bench.summarize(cache, t, "cmd", [0, 1])["methods"]["byot"]["per_game_sampled"]
    assert sampled == pytest.approx(at(0.3))


def test_best_screens_picks_each_familys_k_best_known_answer(tmp_path, monkeypatch, capsys):
    """--best-screens K: per family the K best screens at --budget on the tuned PPO, a
    bit-identical draw (a no-op setting) counted once, the Table I record and other budgets
    left out; the command prints one 'METHOD [OVERRIDE ...]' line each and trains nothing."""
    bench = _load_script()
    cfg = "configs/minatar5.yaml"

    def row(method, algo, iqm, own=(), budget=327680, per_game=None):
        spec = bench.METHOD_SPECS[method]
        return {"method": method, "algo": algo, "overrides": [*spec.overrides, *own], "budget_per_game": budget,
                "config": cfg, "source": "cache", "dev_seeds": [0],
                "dev_score": {"iqm": iqm, "per_game": per_game or {"breakout": iqm}}}

    rows = [row("multitask_ppo", "multitask_ppo", 1.0), row("multitask_ppo", "multitask_ppo", 1.4, ["finetune.lr=2e-3"]),
            row("multitask_ppo", "multitask_ppo", 1.2, ["finetune.updates=5"], per_game={"breakout": 7.0}),
            row("multitask_ppo", "multitask_ppo", 1.2, ["finetune.updates=20"], per_game={"breakout": 7.0}),
            row("multitask_ppo", "multitask_ppo", 9.0, bench.TABLE_I_PPO),
            row("multitask_ppo", "multitask_ppo", 5.0, budget=983040),
            row("pcgrad", "pcgrad", 0.8), row("byot_stop_kl", "byot", 0.9), row("byot", "byot", 0.4),
            row("byot_nd300", "byot", 0.7)]
    got = bench.best_screens(rows, 327680, cfg, 2)
    assert [(b["family"], b["method"], b["overrides"]) for b in got] == [
        ("byot", "byot_stop_kl", []), ("byot", "byot_nd300", []),
        ("multitask_ppo", "multitask_ppo", ["finetune.lr=2e-3"]),
        ("multitask_ppo", "multitask_ppo", ["finetune.updates=5"]),  # updates=20 is the same draw
        ("pcgrad", "pcgrad", [])]
    monkeypatch.setattr(bench, "ledger", lambda cache, reference=None: rows)
    out = bench.main(["--budget", "327680", "--best-screens", "1", "--work", str(tmp_path / "w"),
                      "--snapshot", str(tmp_path / "none.json")])
    assert [b["method"] for b in out["best_screens"]] == ["byot_stop_kl", "multitask_ppo", "pcgrad"]
    assert capsys.readouterr().out.splitlines() == ["byot_stop_kl", "multitask_ppo finetune.lr=2e-3", "pcgrad"]
    assert not (tmp_path / "w" / "partial.json").exists() and not (tmp_path / "none.json").exists()
    with pytest.raises(SystemExit):
        bench.parse_args(["--best-screens", "0"])


def test_choose_takes_each_familys_better_confirmation_known_answer(tmp_path, monkeypatch, capsys):
    """--choose: of each family's two best screens (ranked in the ledger against the stored
    experts), the one whose confirmation on every dev seed at --budget scores higher in the
    ledger against the fixed reference, even where the screens ranked the two the other way;
    a confirmation on fewer dev seeds does not count; it refuses without the fixed reference
    and names what is not yet confirmed."""
    bench = _load_script()
    cfg = "configs/minatar5.yaml"

    def row(method, iqm, own=(), budget=bench.SCREEN_BUDGET, seeds=(0,)):
        spec = bench.METHOD_SPECS[method]
        return {"method": method, "algo": spec.algo, "overrides": [*spec.overrides, *own], "budget_per_game": budget,
                "config": cfg, "source": "cache", "dev_seeds": list(seeds),
                "dev_score": {"iqm": iqm, "per_game": {"breakout": iqm}, "normalised_by": "fixed"}}

    full = dict(budget=983040, seeds=(0, 1, 2))
    screens = [row("multitask_ppo", 2.0, ["finetune.lr=2e-3"]), row("multitask_ppo", 1.4),
               row("multitask_ppo", 1.0, ["ppo.clip=0.1"]), row("byot_stop_kl", 1.6), row("byot", 0.4),
               row("pcgrad", 2.1, ["finetune.lr=2e-3"]), row("pcgrad", 1.9, ["ppo.gae_lambda=0.9"])]
    confirmations = [row("multitask_ppo", 0.7, ["finetune.lr=2e-3"], **full), row("multitask_ppo", 0.9, **full),
                     row("multitask_ppo", 5.0, ["ppo.clip=0.1"], **full),  # not a pick: never chosen
                     row("byot_stop_kl", 0.8, **full), row("byot", 0.6, **full),
                     row("pcgrad", 0.8, ["finetune.lr=2e-3"], **full), row("pcgrad", 0.8, ["ppo.gae_lambda=0.9"], **full),
                     row("pcgrad", 9.0, ["ppo.gae_lambda=0.9"], budget=983040, seeds=(0, 1))]  # two dev seeds only
    got, missing = bench.choose(screens, confirmations, 983040, cfg)
    assert missing == []
    assert [(c["family"], c["method"], c["overrides"], c["iqm"]) for c in got] == [
        ("byot", "byot_stop_kl", [], 0.8),  # 0.8 against byot's 0.6
        ("multitask_ppo", "multitask_ppo", [], 0.9),  # the second screen wins its confirmation
        ("pcgrad", "pcgrad", ["finetune.lr=2e-3"], 0.8)]  # a tie goes to the better screen
    got, missing = bench.choose(screens, confirmations[:-3], 983040, cfg)  # a family is decided on its own picks
    assert [c["family"] for c in got] == ["byot", "multitask_ppo"]
    assert [(m["method"], m["overrides"]) for m in missing] == [
        ("pcgrad", ["finetune.lr=2e-3"]), ("pcgrad", ["ppo.gae_lambda=0.9"])]

    args = ["--choose", "--work", str(tmp_path / "w"), "--snapshot", str(tmp_path / "none.json")]
    with pytest.raises(SystemExit, match="fixed reference"):
        bench.main([*args, "--reference", str(tmp_path / "missing.json")])
    monkeypatch.setattr(bench, "ledger", lambda cache, reference=None: confirmations if reference else screens)
    monkeypatch.setattr("byot_ray.reporting.references.minatar_ppo_reference", lambda path=None: {"seeds": [1000]})
    out = bench.main(args)
    assert [c["method"] for c in out["choose"]] == ["byot_stop_kl", "multitask_ppo", "pcgrad"]
    assert capsys.readouterr().out.splitlines() == ["byot byot_stop_kl", "multitask_ppo multitask_ppo",
                                                    "pcgrad pcgrad finetune.lr=2e-3"]
    monkeypatch.setattr(bench, "ledger", lambda cache, reference=None: confirmations[:-3] if reference else screens)
    with pytest.raises(SystemExit, match=r"\['pcgrad'\] undecided.*missing: pcgrad finetune.lr=2e-3; pcgrad ppo.gae_lambda=0.9"):
        bench.main(args)
    assert capsys.readouterr().out.splitlines() == ["byot byot_stop_kl", "multitask_ppo multitask_ppo"]
    assert not (tmp_path / "w" / "partial.json").exists() and not (tmp_path / "none.json").exists()


def test_chosen_overlays_are_the_committed_choices(tmp_path, capsys):
    """CHOSEN (what may run on test seeds beside the fixed rows) is exactly what --choose decides
    from the committed snapshot: one method overlay per decided family, whose effective config
    is its pick's (the pick's method with its overrides), and no family that is not decided
    yet; the ablations change BYOT's choice."""
    from byot_ray.config import load_config, setting_digest

    bench = _load_script()
    assert bench.TEST_METHODS == {**bench.FIXED_ROWS, **bench.CHOSEN}
    try:
        bench.main(["--choose", "--work", str(tmp_path / "w")])
    except SystemExit as exc:
        assert "undecided" in str(exc), exc  # nothing else may stop it: the reference is committed
    decided = [line.split() for line in capsys.readouterr().out.splitlines() if not line.startswith("[")]
    assert decided, "BYOT's confirmations are committed, so at least BYOT is decided"

    def effective(method, extra=()):
        spec = bench.METHOD_SPECS[method]
        return setting_digest(load_config(bench.ROOT / "configs/minatar5.yaml",
                                          [*spec.overrides, *extra], overlays=list(spec.overlays)))

    by_family = {bench.METHOD_SPECS[m].algo: m for m in bench.CHOSEN}
    assert len(by_family) == len(bench.CHOSEN), "one chosen setting per family"
    assert sorted(by_family) == sorted(f for f, *_ in decided)
    for family, method, *extra in decided:
        assert effective(by_family[family]) == effective(method, extra), (family, by_family[family], method, extra)
    assert bench.ABLATED == by_family["byot"]


def test_anchors_table_known_answer():
    """Our raw scores (the experts greedy and sampled, a chosen method, the fixed reference in
    both modes) beside the published anchors at 1M and 5M, a missing published game shown
    as '-', every row naming how it was measured."""
    bench = _load_script()
    games = ["breakout", "seaquest"]
    summary = {"games": games, "seed_role": "test", "seeds": [100, 101], "env_steps_per_game": 983040,
               "final_eval_episodes": 256,
               "methods": {"ppo_experts": {"per_game": {"breakout": 10.0, "seaquest": 1.0},
                                           "per_game_sampled": {"breakout": 11.0, "seaquest": 2.0}},
                           "byot": {"per_game": {"breakout": 12.0, "seaquest": 3.0}}}}
    pts = lambda a, b: {"per_seed": [{"seed": 1000, "score": a, "stderr": 0.0},  # noqa: E731
                                     {"seed": 1001, "score": b, "stderr": 0.0}]}
    fixed = {"env_steps_per_game": 5079040, "seeds": [1000, 1001], "episodes": 512,
             "games": {"breakout": {"greedy": pts(20.0, 22.0), "sampled": pts(18.0, 18.0)},
                       "seaquest": {"greedy": pts(4.0, 6.0), "sampled": pts(8.0, 8.0)}}}
    published = {"scores": {}}
    for src, agent, _, _ in bench.PUBLISHED_ANCHORS:
        published["scores"].setdefault(src, {})[agent] = {at: {"breakout": 1.5, "seaquest": None} for at in ("1M", "5M")}
    lines = bench.anchors_table(summary, fixed, published, ("byot",)).splitlines()
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert [c[:5] for c in cells[:5]] == [
        ["PPO experts (ours)", "0.98M", "greedy", "10.00", "1.00"],
        ["PPO experts (ours)", "0.98M", "sampled", "11.00", "2.00"],
        [f"{bench.METHOD_SPECS['byot'].label} (ours)", "0.98M", "greedy", "12.00", "3.00"],
        ["PPO reference (ours)", "5.08M", "greedy", "21.00", "5.00"],
        ["PPO reference (ours)", "5.08M", "sampled", "18.00", "8.00"]]
    assert cells[0][5] == "test seeds 100, 101, 256 games each"
    assert len(cells) == 5 + 2 * len(bench.PUBLISHED_ANCHORS)
    assert [c[1] for c in cells[5:]] == ["1M"] * 3 + ["5M"] * 3
    assert all(c[3:5] == ["1.50", "-"] and c[5] for c in cells[5:])


def test_version_2_cache_is_rekeyed_with_its_config_digest(tmp_path):
    """A version-2 cache (one setting per method and seed) loads keyed by setting: while its
    config file has the text the unit ran with, the unit matches today's same settings; a
    setting written as an override that equals the default is the same setting."""
    bench = _load_script()
    a = bench.parse_args(["--config", "configs/smoke.yaml", "--budget", "512"])
    old_settings = {k: v for k, v in bench.settings(a).items() if k != "config_digest"}
    path = tmp_path / "v2.json"
    path.write_text(json.dumps({"version": 2, "entries": {"byot/seed0": {"method": "byot", "seed": 0,
                                                                         "settings": old_settings}}}))
    cache = bench.load_cache(path)
    assert cache["version"] == bench.CACHE_VERSION
    (key, e), = cache["entries"].items()
    assert key == bench.cache_key("byot", 0, e["settings"])
    import hashlib

    text_now = hashlib.sha1((ROOT / "configs/smoke.yaml").read_bytes()).hexdigest()[:12]
    if bench.LEGACY_CONFIG_SHA1["configs/smoke.yaml"] == text_now:
        assert bench.with_settings(cache, bench.settings(a)) == {"byot/seed0": e}
    else:  # its text is gone: listed, matched by nothing
        assert e["settings"]["config_digest"].startswith("text-") and not bench.with_settings(cache, bench.settings(a))
    # the effective config decides: an override equal to the default is no new setting
    from byot_ray.config import load_config

    clip = load_config(ROOT / "configs/smoke.yaml").ppo.clip
    same = bench.parse_args(["--config", "configs/smoke.yaml", "--budget", "512", "--set", f"ppo.clip={clip}"])
    other = bench.parse_args(["--config", "configs/smoke.yaml", "--budget", "512", "--set", f"ppo.clip={clip / 2}"])
    assert bench.settings(same)["config_digest"] == bench.settings(a)["config_digest"]
    assert bench.settings(other)["config_digest"] != bench.settings(a)["config_digest"]
    assert bench.settings(bench.parse_args(["--config", "configs/smoke.yaml", "--budget", "1024"]))["config_digest"] \
        != bench.settings(a)["config_digest"]


def _reference_file(path, scores, stderr=0.0, seeds=(1000,)):
    """A reference table in the layout benchmarks/minatar_reference.py writes."""
    per = lambda g: [{"seed": s, "score": scores[g], "std": 0.0, "stderr": stderr, "episodes": 512} for s in seeds]  # noqa: E731
    path.write_text(json.dumps({"version": 1, "seeds": list(seeds), "budget_per_game": 5_000_000, "episodes": 512,
                                "games": {g: {m: {"score": scores[g], "per_seed": per(g)} for m in ("greedy", "sampled")}
                                          for g in scores}}))
    return path


def test_fixed_reference_is_the_primary_normaliser_known_answer(tmp_path, monkeypatch, capsys):
    """With a reference table, every method gets its scores normalised by it (point and
    interval; an exact reference gives a zero-width interval on one seed), the ledger scores by
    it, and a game whose reference is less than a point above random is named."""
    from byot_ray.reporting.references import minatar_reference_scores

    bench = _load_script()
    monkeypatch.setattr(bench, "EARLIER_STUDIES", ())
    rnd = minatar_reference_scores("random")
    games = sorted(rnd)
    ref = {g: rnd[g] + (0.5 if g == "seaquest" else 10.0) for g in games}  # seaquest: a sub-point range
    path = _reference_file(tmp_path / "ref.json", ref)
    a = bench.parse_args(["--budget", "512", "--seeds", "0", "--methods", "byot", "--reference", str(path)])
    want = bench.settings(a)
    score = {g: rnd[g] + 0.25 * (ref[g] - rnd[g]) for g in games}  # a quarter of the way on every game
    u = _unit("byot", 0, score, want, tmp_path=tmp_path)
    cache = {"version": bench.CACHE_VERSION, "entries": {bench.cache_key("byot", 0, want): u}}
    table = bench.summarize(cache, a, "cmd")
    assert table["primary_normaliser"] == "fixed_reference"
    assert table["fixed_reference"]["sub_point_games"] == ["seaquest"]
    block = table["methods"]["byot"]["reference_normalised"]
    assert block["per_game"] == pytest.approx({g: 0.25 for g in games})
    assert block["iqm"] == pytest.approx(0.25) and block["iqm_ci"] == pytest.approx([0.25, 0.25])
    (row,) = bench.ledger(cache, path)
    assert row["dev_score"]["iqm"] == pytest.approx(0.25) and "fixed reference" in row["dev_score"]["normalised_by"]
    # the ledger's table: the screens as ranked (stored experts) with the fixed reference's IQM beside
    (stored,) = bench.ledger(cache)
    lines = bench.ledger_table([stored], 512, a.config, [row]).splitlines()
    assert lines[0] == ("| family | setting (method + overrides) | dev seeds | IQM ENS, stored experts | "
                        "IQM, fixed reference | " + " | ".join(games) + " |")
    cells = [c.strip() for c in lines[2].split("|")[1:-1]]
    assert cells[:5] == ["BYOT", "`byot`", "0", f"{100 * stored['dev_score']['iqm']:.1f}%", "25.0%"]
    assert bench.ledger_table([row], 512, a.config).splitlines()[0].count("IQM") == 1
    # the results table leads with it: its IQM, median and mean, then the same-budget experts' IQM ENS
    lines = bench.markdown_table(table).splitlines()
    assert lines[0].startswith("| method (dev seeds 0) | IQM, fixed reference [95% CI] | IQM ENS, same-budget experts [95% CI] | median | mean |")
    cells = [c.strip() for c in lines[2].split("|")[1:-1]]
    assert cells[1] == "25.0% [25.0%, 25.0%]" and cells[3:5] == ["25.0%", "25.0%"]
    r = table["methods"]["byot"]
    assert cells[2] == f"{100 * r['iqm']:.1f}% [{100 * r['iqm_ci'][0]:.1f}%, {100 * r['iqm_ci'][1]:.1f}%]"
    # the figure's bars and reference lines and the console table read it too
    drawn = {}
    monkeypatch.setattr(bench.analysis, "bars_and_curves_figure",
                        lambda methods, games, random, expert, title, ylabel, path, **kw: drawn.update(
                            bars=[(m.point, m.ci) for m in methods], lines=expert, title=title, **kw))
    monkeypatch.setattr("matplotlib.pyplot.close", lambda fig: None)
    bench.plot(table, tmp_path / "fig.png")
    assert drawn["bars"] == [(pytest.approx(0.25), pytest.approx((0.25, 0.25)))]
    assert drawn["lines"] == pytest.approx(ref) and drawn["reference_label"] == "fixed reference"
    assert "fixed reference" in drawn["title"]
    bench.print_summary(table)
    head, line = capsys.readouterr().out.strip().splitlines()
    assert "IQM, fixed ref." in head and line.split()[:5] == ["byot", "0.250", "[", "0.250,", "0.250]"]
    # no table: the same-budget experts' reading only, said so
    b = bench.parse_args(["--budget", "512", "--seeds", "0", "--methods", "byot", "--reference", str(tmp_path / "none.json")])
    assert bench.summarize(cache, b, "cmd")["primary_normaliser"] == "same_budget_experts"


def test_reference_table_end_to_end(tmp_path, one_ray):
    """benchmarks/minatar_reference.py at a tiny budget: each seed's experts played greedy and
    sampled; the table's per-seed scores are those the run's own policies give when played
    again, its score their mean; a second call trains nothing; dev and test seeds are refused."""
    import importlib.util

    from byot_ray.learning.evaluation import evaluate_games, run_policies
    from byot_ray.reporting.references import minatar_ppo_reference, reference_points

    spec = importlib.util.spec_from_file_location("minatar_reference", ROOT / "benchmarks" / "minatar_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for bad in (["--seeds", "0"], ["--seeds", "100"], ["--seeds", "5"]):
        with pytest.raises(SystemExit):
            mod.parse_args(bad)
    argv = ["--config", "configs/smoke.yaml", "--budget", "256", "--episodes", "4", "--no-progress",
            "--set", "games=[breakout]", "runtime.num_cpus=2",
            "--work", str(tmp_path / "work"), "--snapshot", str(tmp_path / "snap.json"), "--out", str(tmp_path / "ref.json")]
    ref = mod.main(argv)
    assert ref == {k: v for k, v in minatar_ppo_reference(tmp_path / "ref.json").items() if k != "version"}
    assert ref["seeds"] == [1000, 1001] and ref["episodes"] == 4 and set(ref["games"]) == {"breakout"}
    cache = json.loads((tmp_path / "work" / "partial.json").read_text())["entries"]
    for e in cache.values():
        cfg, games, policies = run_policies(e["run_dir"])
        for mode in ("greedy", "sampled"):
            again = evaluate_games(cfg, games, policies, e["seed"], 4, greedy=(mode == "greedy"))
            assert again["breakout"]["score"] == e["played"][mode]["breakout"]["score"]
    for mode in ("greedy", "sampled"):
        pts = reference_points(ref, mode)["breakout"]
        assert [s for s, _ in pts] == [e["played"][mode]["breakout"]["score"] for e in
                                       sorted(cache.values(), key=lambda e: e["seed"])]
        assert ref["games"]["breakout"][mode]["score"] == pytest.approx(sum(s for s, _ in pts) / 2)
    import byot_ray.algorithms.loop

    def no_training(*a, **k):
        raise AssertionError("a finished reference seed was trained again")

    (tmp_path / "work" / "partial.json").unlink()  # another machine: only the snapshot
    byot_ray.algorithms.loop.train, saved = no_training, byot_ray.algorithms.loop.train
    try:
        assert mod.main(argv)["games"] == ref["games"]
        # the default written as an override is the same setting: nothing trains
        from byot_ray.config import load_config

        lam = load_config(ROOT / "configs/smoke.yaml").ppo.gae_lambda
        same = [*argv[:argv.index("--work")], f"ppo.gae_lambda={lam}", *argv[argv.index("--work"):]]
        assert mod.main(same)["games"] == ref["games"]
    finally:
        byot_ray.algorithms.loop.train = saved


def test_import_joins_a_screens_units_into_the_ledger(tmp_path, monkeypatch):
    """A screen run in its own work folder (a version-2 cache, as screens before version 3
    wrote) joins the benchmark's cache and the snapshot with --import; the ledger then lists
    its setting beside the benchmark's own, and the table is still the benchmark's setting's."""
    from byot_ray.reporting.references import minatar_reference_scores

    bench = _load_script()
    monkeypatch.setattr(bench, "EARLIER_STUDIES", ())
    rnd = minatar_reference_scores("random")
    games = sorted(rnd)
    base = ["--budget", "512", "--seeds", "0", "--methods", "ppo_experts", "--final-episodes", "0",
            "--work", str(tmp_path / "work"), "--snapshot", str(tmp_path / "snap.json"),
            "--out", str(tmp_path / "out.json"), "--plot", str(tmp_path / "out.png")]
    mine, screen = bench.parse_args(base), bench.parse_args(base + ["--set", "ppo.clip=0.3"])
    unit = lambda want, f: {**_unit("ppo_experts", 0, {g: rnd[g] + f for g in games}, want, tmp_path=tmp_path),  # noqa: E731
                            "final": {g: rnd[g] + f for g in games}, "final_train_return": {}}
    bench.save_cache(tmp_path / "work" / "partial.json", {"version": bench.CACHE_VERSION, "entries": {
        bench.cache_key("ppo_experts", 0, bench.settings(mine)): unit(bench.settings(mine), 1.0)}})
    old = {k: v for k, v in bench.settings(screen).items() if k != "config_sha1"}  # as version 2 had it
    (tmp_path / "screen.json").write_text(json.dumps({"version": 2, "entries": {"ppo_experts/seed0": unit(old, 2.0)}}))
    data = bench.main(base + ["--from-cache", "--import", str(tmp_path / "screen.json"), "--write-snapshot"])
    assert {tuple(r["overrides"]) for r in data["ledger"]} == {(), ("ppo.clip=0.3",)}
    assert data["dev"]["methods"]["ppo_experts"]["per_game"] == pytest.approx({g: rnd[g] + 1.0 for g in games})
    assert len(bench.load_cache(tmp_path / "snap.json")["entries"]) == 2


def test_every_committed_unit_re_derives_its_setting():
    """Each unit of the committed snapshot gets its recorded config digest again from its
    file, budget, evaluation and overrides today. A change of a config file or of the code's
    defaults that would orphan the committed units (or let them pass for another setting)
    fails here: either it is meant, and the units' overrides are rewritten to say what they
    ran with, or it is a bug."""
    bench = _load_script()
    snapshot = json.loads((ROOT / "benchmarks/results/learning_minatar.cache.json").read_text())
    assert snapshot["version"] == bench.CACHE_VERSION and snapshot["entries"]
    for key, e in snapshot["entries"].items():
        st = e["settings"]
        if st["config_digest"].startswith("text-"):  # ran on a config text that is gone: matched by nothing
            continue
        again = bench._effective_digest(ROOT / st["config"], st["budget"], st["eval_every"], st["eval_episodes"],
                                        st["extra"])
        assert again == st["config_digest"], (key, st["extra"])
        assert key == bench.cache_key(e["method"], e["seed"], st)


def _assert_rerenders(bench, path: str, tmp_path: Path) -> dict:
    """Run the committed JSON's own command (``--from-cache``: trains nothing) with its outputs
    in ``tmp_path`` and without its report, and assert it renders that JSON again, all but its
    date and command line. Returns the committed JSON."""
    import shlex

    committed = json.loads((ROOT / path).read_text())
    argv = shlex.split(committed["command"])
    assert argv[:2] == ["python", "benchmarks/learning_minatar.py"] and "--from-cache" in argv
    argv = argv[2:]
    if "--report" in argv:  # the figures are not compared: drawing them needs the runs' store
        i = argv.index("--report")
        del argv[i:i + 2]
    again = bench.main(argv + ["--work", str(tmp_path / "work"), "--out", str(tmp_path / "out.json"),
                               "--plot", str(tmp_path / "out.png")])

    def strip(d):
        return {k: (strip(v) if isinstance(v, dict) and k in ("dev", "test") else v)
                for k, v in d.items() if k not in ("date", "command")}
    assert strip(json.loads(json.dumps(again))) == strip(committed), f"{path} is not what its command renders"
    return committed


def test_the_committed_results_and_the_pages_tables_are_the_snapshot_s(tmp_path, capsys):
    """benchmarks/results/learning_minatar.json is what its own command renders from the
    committed snapshot today (all but its date and command line), and the tables the README
    and the learning page show are that JSON's: a number on a page comes from a unit."""
    bench = _load_script()
    committed = _assert_rerenders(bench, "benchmarks/results/learning_minatar.json", tmp_path)
    capsys.readouterr()

    from byot_ray.reporting.references import minatar_ppo_reference

    summary = committed[committed["reported"]]
    fixed = minatar_ppo_reference(bench._path(bench.parse_args([]).reference))
    results, anchors = bench.markdown_table(summary), bench.anchors_table(summary, fixed, bench.published_anchors())
    for page in ("README.md", "docs/results/learning.md"):
        text = (ROOT / page).read_text()
        assert results in text, f"{page}: the results table is not the committed JSON's (--markdown)"
        assert anchors in text, f"{page}: the anchors table is not the committed JSON's (--anchors-markdown)"
    learning = (ROOT / "docs/results/learning.md").read_text()
    assert bench.targets_markdown(committed["targets"][committed["reported"]]) in learning


def test_the_committed_ablations_and_their_pages_table_are_the_snapshot_s(tmp_path, capsys):
    """benchmarks/results/ablations_minatar.json is what its own command renders from the
    committed snapshot, and the point-by-point table of the README and the ablations page is
    its rows' rendering (``--ablations-markdown``), with the rule it states."""
    from byot_ray.reporting.ablations import RULE, markdown

    bench = _load_script()
    committed = _assert_rerenders(bench, "benchmarks/results/ablations_minatar.json", tmp_path)
    capsys.readouterr()
    block = committed["ablations"]
    assert block["rule"] == RULE and {r["claim"] for r in block["rows"]} == {"resnet", "shared_decoder", "one_hot",
                                                                              "centroid"}
    assert all(n >= 3 for r in block["rows"] for n in r["seeds"].values()), "the ablations are read on 3+ test seeds"
    table = markdown(block["rows"])
    for page in ("README.md", "docs/results/ablations.md"):
        assert table in (ROOT / page).read_text(), f"{page}: the ablations table is not the committed JSON's"
    assert RULE in (ROOT / "docs/results/ablations.md").read_text()


def test_a_changed_default_is_written_into_the_units_that_ran_with_the_old_one(tmp_path):
    """scripts/explicit_default.py: a unit that ran on the old default gets it as an override,
    one that ran with the new value as an override loses it, only where the digest proves it;
    digests (and so cache keys) stay as they were."""
    spec = importlib.util.spec_from_file_location("explicit_default", ROOT / "scripts" / "explicit_default.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    bench = tool._bench()
    config = tmp_path / "minatar5.yaml"
    import re

    text = (ROOT / "configs/minatar5.yaml").read_text()
    assert len(re.findall(r"^  gae_lambda: .*$", text, flags=re.M)) == 1

    def with_lambda(value):
        return re.sub(r"^  gae_lambda: .*$", f"  gae_lambda: {value}", text, flags=re.M)

    config.write_text(with_lambda(0.95))  # the old default

    def unit(extra, cfg=str(config)):
        return {"settings": {"budget": 512, "config": cfg, "eval_every": 1, "eval_episodes": 4, "extra": extra,
                             "config_digest": bench._effective_digest(Path(cfg) if cfg != "other" else config,
                                                                      512, 1, 4, extra)}}

    entries = {"old_default": unit([]), "lr": unit(["finetune.lr=2e-3"]), "new_value": unit(["ppo.gae_lambda=0.9"]),
               "explicit_old": unit(["ppo.gae_lambda=0.95"]), "other_config": {**unit([]), "settings": {
                   **unit([])["settings"], "config": "other"}}}
    before = {k: e["settings"]["config_digest"] for k, e in entries.items()}
    config.write_text(with_lambda(0.9))  # the new default
    done = tool.explicit(entries, "ppo.gae_lambda=0.95", str(config))
    assert done == {"old_default": ["added ppo.gae_lambda=0.95"], "lr": ["added ppo.gae_lambda=0.95"],
                    "new_value": ["dropped ppo.gae_lambda=0.9 (now the default)"]}
    assert entries["lr"]["settings"]["extra"] == ["finetune.lr=2e-3", "ppo.gae_lambda=0.95"]
    assert entries["new_value"]["settings"]["extra"] == [] and entries["other_config"]["settings"]["extra"] == []
    assert {k: e["settings"]["config_digest"] for k, e in entries.items()} == before
    for k in ("old_default", "lr", "new_value", "explicit_old"):  # each now says what it ran with
        st = entries[k]["settings"]
        assert bench._effective_digest(config, 512, 1, 4, st["extra"]) == st["config_digest"], k
    assert tool.explicit(entries, "ppo.gae_lambda=0.95", str(config)) == {}  # once only


def test_time_iterations_side_by_side(tmp_path, one_ray):
    """--time-iterations: one fresh one-iteration run per method and round, the order reversed
    every other round, each method's seconds and their median in --timing; nothing trained into
    the cache."""
    bench = _load_script()
    timing = tmp_path / "timing.json"
    argv = _argv(tmp_path, "--time-iterations", "2", "--timing", str(timing))
    argv[argv.index(GAMES)] = "games=[breakout]"  # one game: the order and the medians are what is checked
    data = bench.main(argv)
    assert json.loads(timing.read_text()) == json.loads(json.dumps(data))
    assert data["order"] == ["byot", "ppo_experts", "ppo_experts", "byot"] and data["seed"] == 0
    assert data["config"] == "configs/smoke.yaml" and "cores" in data["machine"]
    for m in ("byot", "ppo_experts"):
        t = data["methods"][m]["iteration_s"]
        assert len(t) == 2 and all(x > 0 for x in t)
        assert data["methods"][m]["median_s"] == pytest.approx(sum(t) / 2)
    assert not (tmp_path / "work" / "partial.json").exists() and not (tmp_path / "snapshot.json").exists()


def test_differences_known_answer():
    """What --reproduce compares: every learning field and history, not the timings."""
    bench = _load_script()
    unit = {"games": ["breakout"], "final": {"breakout": 5.5}, "final_train_return": {"breakout": 4.0},
            "iterations": 2, "env_steps_per_game": 512, "steps_per_iteration": 256,
            "final_eval": {"episodes": 8, "per_game": {"breakout": {"score": 5.5, "episodes": 8}}},
            "history": {"eval/score/breakout": [[256, 1.0], [512, 5.5]], "perf/iteration_s": [[256, 3.1]]},
            "wall_s": 10.0, "machine": "A", "mlflow_run_id": "a", "finished_at": "t0"}
    rerun = {**unit, "wall_s": 12.0, "machine": "B", "mlflow_run_id": "b", "finished_at": "t1",
             "history": {**unit["history"], "perf/iteration_s": [[256, 9.9]]}}
    assert bench.differences(unit, rerun) == []
    assert bench.differences(unit, {**rerun, "final": {"breakout": 5.5000001}}) == [
        "final.breakout: stored 5.5, re-run 5.5000001"]
    late = {**rerun["history"], "eval/score/breakout": [[256, 1.0], [512, 5.0]]}
    assert bench.differences(unit, {**rerun, "history": late}) == [
        "history.eval/score/breakout[1][1]: stored 5.5, re-run 5.0"]
    assert bench.differences(unit, {**rerun, "iterations": 2.0}) == ["iterations: stored 2, re-run 2.0"]
    fewer = {k: v for k, v in rerun["history"].items() if k != "eval/score/breakout"}
    assert bench.differences(unit, {**rerun, "history": fewer}) == ["history.eval/score/breakout: only in the stored unit"]
    assert bench.differences({k: v for k, v in unit.items() if k != "final_eval"}, rerun) == []  # not stored: not compared


def test_targets_known_answer():
    """The targets on a made-up table whose answers are known: BYOT's choice at 0.6 against
    experts at 0.5 (met), its low end 0.45 under PCGrad's high end 0.5 (missed); raw scores
    against the DQN anchor, 4 of 5 needed; a sub-point reference game named."""
    bench = _load_script()
    games = ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]
    dqn = {"asterix": 7.0, "breakout": 9.0, "freeway": 47.0, "seaquest": 1.0, "space_invaders": 33.0}
    agg = lambda iqm, lo, hi: {"iqm": iqm, "iqm_ci": [lo, hi]}  # noqa: E731
    row = lambda iqm, lo, hi, raw: {"per_game": raw, "reference_normalised": agg(iqm, lo, hi),  # noqa: E731
                                    **agg(9.0, 9.0, 9.0)}  # the second reading: never read here
    above = dict(zip(games, (8.0, 9.0, 48.0, 2.0, 34.0)))  # at or above on all 5 (breakout equal)
    short = {**above, "breakout": 8.9, "freeway": 46.0}  # 3 of 5
    summary = {"games": games, "seed_role": "test", "seeds": [100, 101, 102],
               "primary_normaliser": "fixed_reference", "same_budget_sub_point_games": [],
               "fixed_reference": {"sub_point_games": ["seaquest"]},
               "methods": {"byot": row(0.2, 0.1, 0.3, short), "ppo_experts": row(0.5, 0.4, 0.6, above),
                           "byot_stop_kl": row(0.6, 0.45, 0.7, {**above, "seaquest": 0.5}),
                           "multitask_ppo_lr2e3": row(0.4, 0.3, 0.44, above),
                           "pcgrad_lr2e3": row(0.45, 0.4, 0.5, above)}}
    published = {"scores": {"minatar_paper": {"DQN": {"1M": dqn}}}}
    t = bench.targets(summary, published)
    assert t["byot_at_least_experts"] == {"byot": "byot_stop_kl", "byot_iqm": 0.6, "experts_iqm": 0.5, "met": True}
    assert t["byot_ci_above_baselines"]["baselines_ci_high"] == {"multitask_ppo_lr2e3": 0.44, "pcgrad_lr2e3": 0.5}
    assert t["byot_ci_above_baselines"]["met"] is False  # 0.45 is above 0.44 but not above 0.5
    assert t["dqn_1m"]["needed"] == 4
    assert t["dqn_1m"]["games_at_or_above"]["byot"] == ["asterix", "seaquest", "space_invaders"]
    assert t["dqn_1m"]["met"] == {"byot": False, "ppo_experts": True, "byot_stop_kl": True,
                                  "multitask_ppo_lr2e3": True, "pcgrad_lr2e3": True}
    assert t["no_sub_point_reference"] == {"sub_point_games": ["seaquest"], "met": False}
    # the same table without the fixed reference: the same-budget reading decides, and only it
    summary2 = {**summary, "fixed_reference": None, "primary_normaliser": "same_budget_experts"}
    t2 = bench.targets(summary2, published)
    assert t2["byot_at_least_experts"]["byot_iqm"] == 9.0 and t2["no_sub_point_reference"]["met"] is True
    lines = bench.targets_markdown(t).splitlines()
    assert lines[0] == "| target (test seeds 100, 101, 102) | measured | verdict |"
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert cells[0][1:] == ["60.0% against 50.0%", "met"]
    assert cells[1][1:] == ["45.0% against 44.0% (multi-task PPO, lr 2e-3), 50.0% (PCGrad, lr 2e-3)", "**missed**"]
    assert cells[2][1:] == ["3: asterix, seaquest, space_invaders", "**missed**"]
    assert cells[-1][1:] == ["seaquest", "**missed**"]
    # a table without BYOT's choice or the baselines keeps only what it can decide
    only = {**summary, "methods": {"ppo_experts": summary["methods"]["ppo_experts"]}}
    assert set(bench.targets(only, published)) == {"normaliser", "seed_role", "seeds", "dqn_1m", "no_sub_point_reference"}
