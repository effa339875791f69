"""Every benchmark script runs, through the library, at a tiny size (its real output
files are never touched: each writes into the test's folder). The learning benchmark
has its own test (test_learning_benchmark.py)."""

import importlib.util
import json
from pathlib import Path

import mlflow
import pytest
import torch
from conftest import sqlite_store, starts_ray

ROOT = Path(__file__).resolve().parent.parent


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.ray
def test_determinism_recording_matches_the_committed_one(tmp_path):
    """Our regression test: BYOT on the smoke config gives, bit for bit, the recorded
    evaluation histories, results and final weights (where the machine is the recording's:
    floats may legitimately differ on another CPU or numeric stack; there the recording
    itself is checked on one smoke game)."""
    det = _script("determinism")
    committed = json.loads((ROOT / "benchmarks/results/determinism.json").read_text())
    suite = "smoke" if committed["machine"] == det.machine() else "smoke1"
    record = tmp_path / "det.json"
    sqlite_store(tmp_path / "a" / "mlflow.db")  # the store the script names under --work
    assert det.main(["--record", str(record), "--work", str(tmp_path / "a"), "--suites", suite,
                     "--algos", "byot"]) == 0
    data = json.loads(record.read_text())
    now = {suite: {"byot": data[suite]["byot"]}}
    assert data[suite]["byot"]["weights"]["student"] and data[suite]["byot"]["history"]
    assert [r["game"] for r in data[suite]["byot"]["results"]] == (["breakout"] if suite == "smoke1" else
                                                                   ["asterix", "breakout", "freeway", "seaquest",
                                                                    "space_invaders"])
    changed = json.loads(json.dumps(data))
    changed[suite]["byot"]["weights"]["student"] = "0" * 64  # one weight digest differs
    assert det.compare(data, now) == [] and "weights differ" in det.compare(changed, now)[0]
    renormed = json.loads(json.dumps(data))  # a re-measured reference changes only the ENS column
    renormed[suite]["byot"]["results"][0]["ens"] = "0.123"
    assert det.compare(renormed, now) == []
    if suite != "smoke":
        pytest.skip(f"recorded on {committed['machine']}, this machine is {det.machine()}")
    assert det.compare(committed, now) == []


@pytest.fixture(scope="module")
@starts_ray
def tiny_experts(tmp_path_factory):
    """Two single-game experts trained by benchmarks/minatar_experts.py at a tiny size."""
    tmp = tmp_path_factory.mktemp("experts")
    ref = tmp / "reference.json"
    sqlite_store(tmp / "w" / "mlflow.db")
    out = _script("minatar_experts").main([
        "--config", str(ROOT / "configs/smoke.yaml"), "--budget", "256", "--games", "breakout", "space_invaders",
        "--episodes", "4", "--work", str(tmp / "w"), "--reference", str(ref), "--no-progress",
        "--set", "runtime.num_cpus=2"])
    return tmp, ref, out


def test_experts_benchmark_trains_through_algo_ppo_experts(tiny_experts, tmp_path):
    bench = _script("minatar_experts")
    _tmp, ref, out = tiny_experts
    data = json.loads(ref.read_text())
    assert set(data["expert"]) == {"breakout", "space_invaders"} and data["expert"] == json.loads(json.dumps(out))
    for g, r in out.items():
        assert r["episodes"] == 4 and r["env_steps"] == 256 and r["train_curve"][-1][0] == 256
        ckpt = torch.load(r["checkpoint"], weights_only=True)  # loadable as an offline expert
        assert ckpt["game"] == g and ckpt["student"]
    assert data["commands"]["expert"].startswith("python benchmarks/minatar_experts.py --config")
    # the same reference read back from the finished run folder, without training
    run_dir = Path(out["breakout"]["checkpoint"]).parents[2]
    again = bench.main(["--from-run", str(run_dir), "--reference", str(tmp_path / "again.json")])
    assert {g: {k: v for k, v in r.items() if k != "train_s"} for g, r in again.items()} == \
        {g: {k: v for k, v in r.items() if k != "train_s"} for g, r in json.loads(json.dumps(out)).items()}


def test_waited_eval_benchmark_plays_a_finished_run_both_ways_to_its_own_scores(tiny_experts, tmp_path):
    _tmp, _ref, out = tiny_experts
    run_dir = Path(out["breakout"]["checkpoint"]).parents[2]
    result = _script("waited_eval").main([str(run_dir), "--episodes", "4", "--pairs", "1", "--workers", "2",
                                          "--out", str(tmp_path / "w.json")])
    r = result["by_episodes"]["4"]
    assert json.loads((tmp_path / "w.json").read_text()) == json.loads(json.dumps(result))
    assert r["scores_identical"] and result["workers"] == 2 and result["algo"] == "ppo_experts"
    assert {k: len(v) for k, v in r["seconds"].items()} == {"one_after_another": 1, "at_once": 1}
    # the run's own last evaluation (4 games per game, each expert on its game): the known answer
    assert r["per_game_score"] == {g: out[g]["score"] for g in ("breakout", "space_invaders")}


def _offline_argv(tiny_experts, tmp_path, eval_episodes: int, *extra) -> list[str]:
    """benchmarks/offline_minatar.py's arguments on the tiny experts, a tiny config and a
    work folder in tmp_path."""
    _tmp, _ref, experts = tiny_experts
    experts_dir = Path(experts["breakout"]["checkpoint"]).parents[1]
    config = tmp_path / "tiny.yaml"
    # whole games long enough that an expert scores (space_invaders), and one that may not (breakout)
    config.write_text(f"base: {ROOT / 'configs/smoke.yaml'}\ngames: [breakout, space_invaders]\n"
                      f"envs: {{minatar: {{max_episode_steps: 300}}}}\neval: {{episodes: {eval_episodes}}}\n")
    sqlite_store(tmp_path / "w" / "mlflow.db")
    return ["--config", str(config), "--experts-dir", str(experts_dir), "--seeds", "0", "--eval-every", "1",
            "--work", str(tmp_path / "w"), "--out", str(tmp_path / "o.json"), "--plot", str(tmp_path / "o.png"),
            *extra, "runtime.num_cpus=2", "mlflow.report=false"]


def test_offline_benchmark_distils_the_experts_caches_units_and_reevaluates(tiny_experts, tmp_path, one_ray):
    """benchmarks/offline_minatar.py on those experts: a dataset, one student, the recovery
    equal to its definition on the logged scores; a re-run trains nothing; --reevaluate
    plays exactly the asked number of games for the student and each expert."""
    bench = _script("offline_minatar")
    argv = _offline_argv(tiny_experts, tmp_path, 8, "--sizes", "256", "--budget", "512")
    first = bench.main(argv)
    unit = json.loads((tmp_path / "w/units.json").read_text())["n256-seed0"]["result"]
    assert first["by_size"]["256"]["seeds"] == [0] and first["student_budget_transitions_per_game"] == 512
    assert unit["dataset_transitions_per_game"] >= 256 and unit["iterations"] >= 1
    assert unit["expert_score"]["space_invaders"] > 0
    defined = {}
    for g in ("breakout", "space_invaders"):  # student / expert; undefined where the expert scored 0
        expert = unit["expert_score"][g]
        assert unit["recovery"][g] == (pytest.approx(unit["student_score"][g] / expert) if expert else None)
        if expert:
            defined[g] = unit["recovery"][g]
    assert first["mean_recovery"] == pytest.approx(sum(defined.values()) / len(defined))
    assert first["games_over_100pct"] == sum(v >= 1.0 for v in defined.values())
    assert json.loads((tmp_path / "o.json").read_text()) == json.loads(json.dumps(first))
    assert (tmp_path / "o.png").stat().st_size > 10_000
    again = bench.main(argv)  # cached: the same student, not a new run
    assert json.loads((tmp_path / "w/units.json").read_text())["n256-seed0"]["result"]["mlflow_run_id"] == \
        unit["mlflow_run_id"]
    assert again["by_size"]["256"]["mean_recovery"] == first["by_size"]["256"]["mean_recovery"]
    re = bench.main(["--from-cache", "--reevaluate", "6"] + argv)["by_size"]["256"]["reevaluated"]
    assert re["episodes"] == 6 and re["seeds"] == [0]
    done = json.loads((tmp_path / "w/reevaluations.json").read_text())["n256-seed0"]
    assert done["space_invaders"]["expert"]["score"] > 0
    for g in ("space_invaders",):
        assert done[g]["student"]["episodes"] == done[g]["expert"]["episodes"] == 6
        assert done[g]["recovery"] == pytest.approx(done[g]["student"]["score"] / done[g]["expert"]["score"])
    # benchmarks/greedy_gap.py on that work folder: its greedy games are the re-evaluation's
    # (the same protocol and seeds), and it plays as many sampling
    gap = _script("greedy_gap").main(["--methods", "--offline", str(tmp_path / "w"), "--sizes", "256",
                                      "--episodes", "6", "--out", str(tmp_path / "gap.json")])
    unit = gap["offline"]["w/n256-seed0"]
    assert unit["distill_temperature"] == 1.0 and json.loads((tmp_path / "gap.json").read_text()) == gap
    for g in ("breakout", "space_invaders"):
        assert unit["student"][g]["greedy"]["score"] == done[g]["student"]["score"]
        assert unit["expert"][g]["greedy"]["score"] == done[g]["expert"]["score"]
        assert unit["student"][g]["sampled"]["episodes"] == unit["expert"][g]["sampled"]["episodes"] == 6


@pytest.mark.ray
def test_runtime_benchmark_runs_tiny(tmp_path):
    bench = _script("runtime")
    out = tmp_path / "runtime.json"
    data = bench.main(["--tiny", "--iterations", "1", "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(data))
    assert data["ship"]["atari"]["transitions"] == 8 * 16
    assert data["loaders"]["minatar"]["arrow"]["load_s"] > 0 and data["loaders"]["minatar"]["ray_data"]["load_s"] > 0
    assert len(data["overhead"]["iteration_s"]) == 1


@pytest.mark.slow
def test_component_and_random_benchmarks_run_tiny(tmp_path):
    out = tmp_path / "components.json"
    _script("components").main(["--seconds", "0.05", "--updates", "1", "--horizon", "16", "--out", str(out)])
    data = json.loads(out.read_text())
    assert data["envs"] and data["ppo"]["atari/nature_cnn"]["params"] > 1_000_000
    assert data["ppo"]["atari/nature_cnn"]["horizon"] == 16 and data["ppo"]["minatar/minatar_cnn"]["updates"] == 1
    ref = tmp_path / "ref.json"
    assert _script("minatar_random").main(["--games", "breakout", "--episodes", "3", "--num-envs", "2",
                                           "--out", str(ref)]) == 0
    breakout = json.loads(ref.read_text())["random"]["breakout"]
    assert breakout["episodes"] == 3 and breakout["truncated"] == 0 and breakout["mean_length"] > 1


@pytest.mark.ray
def test_throughput_benchmark_measures_every_part_side_by_side(tmp_path):
    """benchmarks/throughput.py at a check-it-runs size: every part runs through the
    library (RLlib with exactly our network), and the counts it can know are exact."""
    bench = _script("throughput")
    out, plot = tmp_path / "throughput.json", tmp_path / "throughput.png"
    res = bench.main(["--tiny", "--quiet", "--atari-games", "1", "2", "--byot-atari-games", "1", "--minatar-games", "1",
                      "--num-envs-sweep", "--no-eval-on", "--interleave", "1", "--interleave-teacher", "--out", str(out),
                      "--plot", str(plot)])
    assert json.loads(out.read_text())["ratios"] == res["ratios"]
    pair = res["interleaved"][0]
    assert res["ratios"]["interleaved"]["pairs"] == 1 and pair["order"] == ["cleanrl", "teacher_plain", "teacher_in_ray", "byot"]
    assert pair["teacher_in_ray"]["in_ray"] and not pair["teacher_plain"]["in_ray"]
    assert "teacher_in_ray_vs_cleanrl" in res["ratios"]["interleaved"]
    assert plot.stat().st_size > 10_000
    assert res["cleanrl"]["ours"]["parameters"] == 4_874_931 == res["rllib"]["ours"]["parameters"]
    assert res["cleanrl"]["cleanrl"]["parameters"] == 1_693_875  # CleanRL's own Atari network
    assert set(res["cleanrl"]["side_by_side"]) == {"2"}
    atari = res["byot"]["atari"]["1"]
    assert atari["env_steps_per_iteration"] == 4 * 16 * 1  # num_envs x horizon x N_F, one game
    assert res["byot"]["minatar"]["1"]["env_steps_per_iteration"] == 4 * 16 * 1
    # the MinAtar peer: the recipe with minatar_cnn on our MinAtar env, the ratio byot's over it
    from byot_ray.learning.models import build_model, count_parameters

    assert res["cleanrl"]["minatar"]["1"]["parameters"] == count_parameters(build_model("minatar_cnn", (10, 10, 10), 6))
    assert set(res["ratios"]["minatar_byot_vs_cleanrl"]) == {"1"} and res["ratios"]["minatar_byot_vs_cleanrl"]["1"] > 0
    assert set(atari["split_s"]) == {"env", "inference", "learning", "shipping", "distillation", "waiting"}
    assert all(v >= 0 for v in atari["split_s"].values())
    assert set(atari["peak_rss_mb"]) == {"driver", "teacher", "distiller"}
    assert all(v > 50 for v in atari["peak_rss_mb"].values())
    for key in ("byot_vs_cleanrl", "byot_vs_rllib", "rollout_vs_limit", "ray_layer_share_at_nf100",
                "bytes_per_transition"):
        assert key in res["ratios"], key
    assert set(res["ratios"]["byot_vs_cleanrl"]) == {"1"}
    # the variants (--bf16, --variants) run these same children with their overrides: which ones,
    # the recipe under one, and their ratios from known numbers are the next test's
    assert "bf16" not in res["ratios"]
    assert res["command"].startswith("python benchmarks/throughput.py --tiny") and res["machine"]


def test_throughput_interleaved_pairs_known_answer():
    """--interleave: pairs alternate ABBA, and the ratio is the median of the pairs' ratios
    (numbers known in advance)."""
    bench = _script("throughput")
    assert [bench.interleave_order(k) for k in range(3)] == [["cleanrl", "byot"], ["byot", "cleanrl"],
                                                              ["cleanrl", "byot"]]
    pairs = [{"cleanrl": {"env_steps_per_s": c}, "byot": {"iteration_env_steps_per_s": i, "finetune_env_steps_per_s": f}}
             for c, i, f in ((200.0, 180.0, 190.0), (100.0, 95.0, 110.0), (250.0, 200.0, 250.0))]
    got = bench.ratios({"interleaved": pairs})["interleaved"]
    assert got == {"byot_vs_cleanrl": 0.9, "byot_finetune_vs_cleanrl": 1.0, "pairs": 3,
                   "per_pair_byot_vs_cleanrl": [0.9, 0.95, 0.8], "per_pair_byot_finetune_vs_cleanrl": [0.95, 1.1, 1.0]}
    assert bench.interleave_order(1, teacher=True) == ["byot", "teacher_in_ray", "teacher_plain", "cleanrl"]
    for p, t in zip(pairs, (150.0, 120.0, 200.0)):
        p["teacher_plain"] = p["teacher_in_ray"] = {"env_steps_per_s": t}
    got = bench.interleaved_ratios(pairs)
    assert got["teacher_plain_vs_cleanrl"] == got["teacher_in_ray_vs_cleanrl"] == 0.8
    assert got["per_pair_teacher_in_ray_vs_cleanrl"] == [0.75, 1.2, 0.8]
    assert bench.parse_args(["--interleave", "4"]).interleave == 4 and bench.parse_args([]).interleave == 0


def test_throughput_minatar_alone_ratios_and_plot_known_answer(tmp_path):
    """The MinAtar cases alone (``--atari-games`` with no count): byot's MinAtar iteration and
    fine-tuning phase over the recipe's loops, per game count, from numbers known in advance,
    and the plot draws without any Atari result."""
    bench = _script("throughput")
    assert bench.parse_args(["--atari-games"]).atari_games == []
    res = {"settings": {"num_envs": 8},
           "cleanrl": {"minatar": {"1": {"aggregate_env_steps_per_s": 5000.0},
                                   "5": {"aggregate_env_steps_per_s": 6000.0}}},
           "byot": {"atari": {}, "minatar": {
               "1": {"iteration_env_steps_per_s": 4000.0, "finetune_env_steps_per_s": 4500.0},
               "5": {"iteration_env_steps_per_s": 4800.0, "finetune_env_steps_per_s": 5400.0}}}}
    assert bench.ratios(res) == {"minatar_byot_vs_cleanrl": {"1": 0.8, "5": 0.8},
                                 "minatar_byot_finetune_vs_cleanrl": {"1": 0.9, "5": 0.9}}
    bench.plot(res, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 0


@pytest.mark.subprocess
def test_throughput_variants_and_their_ratios_known_answer():
    """--bf16 / --variants: which variants run with which overrides (a bad name is refused
    naming it), the CleanRL loop with bf16, fused Adam and a compiled update really has them,
    and each variant's ratios from numbers known in advance."""
    from byot_ray.config import load_config

    bench = _script("throughput")
    got = bench.variants(bench.parse_args(["--bf16", "--variants", "fused", "bf16_fused_compile"]))
    assert got == {"bf16": {"precision": "bf16", "fused_adam": False, "compile": False},
                   "fused": {"precision": "fp32", "fused_adam": True, "compile": False},
                   "bf16_fused_compile": {"precision": "bf16", "fused_adam": True, "compile": True}}
    assert bench.variants(bench.parse_args([])) == {}
    # the CleanRL loops time --repeats updates unless --cleanrl-updates says how many
    assert bench.sizes(bench.parse_args(["--repeats", "2"]))["cleanrl_updates"] == 2
    long = bench.sizes(bench.parse_args(["--repeats", "1", "--cleanrl-updates", "8", "--atari-updates", "100"]))
    assert (long["cleanrl_updates"], long["byot_iterations"]) == (8, 2)
    assert "finetune.updates=100" in long["atari_overrides"]
    for bad in ("fp16", "fused_fused"):
        with pytest.raises(SystemExit):
            bench.parse_args(["--variants", bad])
    with pytest.raises(ValueError, match="'fp16' is not"):
        bench.parse_variant("fp16")
    for v in got.values():
        cfg = load_config(ROOT / "configs/atari40.yaml", bench.variant_overrides(v))
        assert (cfg.model.precision, cfg.model.fused_adam, cfg.model.compile) == (v["precision"], v["fused_adam"], v["compile"])

    loop = bench.case_cleanrl({"game": "Breakout", "device": "cpu", "num_envs": 2, "horizon": 8, "threads": 1,
                               "net": "cleanrl", "updates": 1, **got["bf16_fused_compile"]})
    assert loop["fused_adam"] is True and loop["compile"] is True and loop["precision"] == "bf16"
    assert loop["env_steps_per_s"] > 0

    it = lambda v: {"1": {"iteration_env_steps_per_s": v, "finetune_env_steps_per_s": v, "ray_layer_share": 0.0,  # noqa: E731
                          "ray_layer_share_at_nf100": 0.0, "bytes_per_transition": 1.0,
                          "rollout_env_steps_per_s_per_game": v}}
    res = {"cleanrl": {"ours": {"env_steps_per_s": 200.0}, "cleanrl": {"env_steps_per_s": 250.0},
                       "ours_fused": {"env_steps_per_s": 220.0}},
           "byot": {"atari": it(160.0), "atari_fused": it(176.0), "atari_eval_on": it(150.0),
                    "minatar": {"5": {"iteration_env_steps_per_s": 8000.0}},
                    "minatar_fused": {"5": {"iteration_env_steps_per_s": 9000.0}}}}
    ratios = bench.ratios(res)
    assert ratios["fused"] == {"byot_vs_cleanrl": 176.0 / 200.0, "byot_vs_cleanrl_fused": 176.0 / 220.0,
                               "byot_vs_byot_fp32": 176.0 / 160.0, "minatar_byot_vs_byot_fp32": {"5": 9000.0 / 8000.0}}
    assert "bf16" not in ratios and "eval_on" not in ratios


def test_offline_benchmark_student_driven_distils_from_the_live_experts(tiny_experts, tmp_path, one_ray):
    """--student-driven: no dataset; the live experts label a play half the student's; the
    unit's "size" is its budget (every transition fresh), its recovery the definition on the
    experts' scores the run logged, and --reevaluate finds the run by its name."""
    bench = _script("offline_minatar")
    argv = _offline_argv(tiny_experts, tmp_path, 4, "--student-driven", "0.5", "--budget", "256", "--reevaluate", "4")
    got = bench.main(argv)
    assert not (tmp_path / "w" / "datasets").exists()
    unit = json.loads((tmp_path / "w/units.json").read_text())["live-sd0.5-seed0"]["result"]
    assert unit["student_driven"] == 0.5 and unit["dataset_transitions_per_game"] == 256 and unit["size"] == 256
    for g, expert in unit["expert_score"].items():
        assert unit["recovery"][g] == (pytest.approx(unit["student_score"][g] / expert) if expert else None)
    assert got["student_driven"] == 0.5 and got["by_size"]["256"]["reevaluated"]["episodes"] == 4
    client = mlflow.tracking.MlflowClient(f"sqlite:///{tmp_path / 'w' / 'mlflow.db'}")
    run = client.get_run(unit["mlflow_run_id"])
    assert run.data.params["offline_pd.student_driven"] == "0.5" and run.info.run_name.startswith("offline_pd-live-sd0.5-seed0/")


def test_offline_benchmark_pools_experts_seeds_known_answer(tmp_path):
    """--pool: a game's recovery is the mean over the experts' seeds of each seed's
    re-evaluated recovery; a file without that size re-evaluated is refused naming it."""
    bench = _script("offline_minatar")

    def result(seed, recovery, read=983_040):
        return {"experts": f"/c/runs/ppo_experts-seed{seed}/1/experts", "expert_budget_per_game": 1_000_000,
                "student_budget_transitions_per_game": read, "machine": "m", "by_size": {"100": {"dataset_transitions_per_game": 128, "reevaluated": {
                    "seeds": [0, 1], "episodes": 512, "mean_recovery": sum(recovery.values()) / 2,
                    "per_game_recovery": recovery}}}}
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(result(0, {"breakout": 0.875, "asterix": 1.125})))
    b.write_text(json.dumps(result(1, {"breakout": 1.0, "asterix": 0.9375})))
    got = bench.main(["--pool", str(a), str(b), "--pool-size", "100", "--out", str(tmp_path / "p.json")])
    assert got == json.loads((tmp_path / "p.json").read_text())
    assert got["per_game_recovery"] == {"asterix": 1.03125, "breakout": 0.9375}
    assert got["mean_recovery"] == 0.984375 and got["games_over_100pct"] == 1 and got["games_over_95pct"] == 1
    assert got["seeds"] == {"experts": [0, 1], "students": [0, 1]} and got["targets_met"] == {
        "mean_recovery": True, "games_at_100pct": False}
    assert got["student_budget_transitions_per_game"] == 983_040
    with pytest.raises(SystemExit, match=r"a\.json has no re-evaluated students at size 1000"):
        bench.main(["--pool", str(a), "--pool-size", "1000", "--out", str(tmp_path / "q.json")])
    driven = tmp_path / "driven.json"  # students that played beside their experts are another recipe
    driven.write_text(json.dumps({**result(1, {"breakout": 1.0, "asterix": 0.9375}), "student_driven": 0.5}))
    with pytest.raises(SystemExit, match=r"mix datasets and student-driven play"):
        bench.main(["--pool", str(a), str(driven), "--pool-size", "100", "--out", str(tmp_path / "q.json")])
    longer = tmp_path / "longer.json"  # students that read twice as much are another recipe
    longer.write_text(json.dumps(result(1, {"breakout": 1.0, "asterix": 0.9375}, read=1_966_080)))
    with pytest.raises(SystemExit, match=r"read different budgets per game .*a\.json': 983040.*longer\.json': 1966080"):
        bench.main(["--pool", str(a), str(longer), "--pool-size", "100", "--out", str(tmp_path / "q.json")])
    assert not (tmp_path / "q.json").exists()
    # --size-study: the pooled result cites another file's recovery per size, re-evaluated where it was
    sizes = {"experts": "/c/e", "expert_budget_per_game": 983_040, "by_size": {
        "1000": {"dataset_transitions_per_game": 1024, "seeds": [0], "mean_recovery": 0.5,
                 "per_game_recovery": {"breakout": 0.5}},
        "100": {"dataset_transitions_per_game": 128, "seeds": [0], "mean_recovery": 0.25,
                "per_game_recovery": {"breakout": 0.25}, "reevaluated": {
                    "episodes": 512, "seeds": [0], "mean_recovery": 0.75, "per_game_recovery": {"breakout": 0.75}}}}}
    c = tmp_path / "c.json"
    c.write_text(json.dumps(sizes))
    cited = bench.main(["--pool", str(a), str(b), "--pool-size", "100", "--size-study", str(c),
                        "--out", str(tmp_path / "p2.json"), "--plot", str(tmp_path / "p2.png")])["size_study"]
    assert (tmp_path / "p2.png").stat().st_size > 10_000
    assert cited["expert_budget_per_game"] == 983_040 and list(cited["by_size"]) == ["100", "1000"]
    assert cited["by_size"]["100"] == {"dataset_transitions_per_game": 128, "mean_recovery": 0.75,
                                       "per_game_recovery": {"breakout": 0.75}, "episodes_per_game": 512,
                                       "seeds": [0]}
    assert cited["by_size"]["1000"]["mean_recovery"] == 0.5 and cited["by_size"]["1000"]["episodes_per_game"] is None
    with pytest.raises(SystemExit, match=r"a\.json holds 1 dataset size\(s\), not several"):
        bench.main(["--pool", str(a), str(b), "--pool-size", "100", "--size-study", str(a),
                    "--out", str(tmp_path / "p3.json")])


def test_offline_benchmark_budget_study_orders_pooled_results_by_recipe_known_answer(tmp_path):
    """--budget-study: pooled results (made here by --pool) grouped by recipe and sorted by the
    transitions each student distilled; a file that is not a pooled result, two files of one
    recipe at one budget and experts of different budgets are refused naming the files."""
    bench = _script("offline_minatar")

    def pooled(name, read, driven, breakout, expert_budget=1_000_000, overrides=(), pool=True):
        files = []
        for seed, r in enumerate((breakout, 1.0)):
            f = tmp_path / f"{name}-seed{seed}.json"
            f.write_text(json.dumps({
                "experts": f"/c/runs/ppo_experts-seed{seed}/1/experts", "expert_budget_per_game": expert_budget,
                "student_budget_transitions_per_game": read, "machine": "m", "student_driven": driven,
                **({"student_overrides": list(overrides)} if overrides else {}),  # older files: none
                "by_size": {"100": {"dataset_transitions_per_game": read if driven else 128, "reevaluated": {
                    "seeds": [0], "episodes": 512, "mean_recovery": r, "per_game_recovery": {"breakout": r}}}}}))
            files.append(str(f))
        if not pool:
            return files
        out = tmp_path / f"{name}.json"
        bench.main(["--pool", *files, "--pool-size", "100", "--out", str(out)])
        return str(out)

    ds2x, ds1x = pooled("ds2x", 2048, None, 0.75), pooled("ds1x", 1024, None, 0.5)
    sd1x = pooled("sd1x", 1024, 0.5, 1.25)
    annealed = pooled("annealed", 1024, 0.5, 1.5, overrides=["distill.anneal_lr=true"])  # same budget, other recipe
    got = bench.main(["--budget-study", ds2x, ds1x, sd1x, annealed, "--out", str(tmp_path / "b.json"),
                      "--plot", str(tmp_path / "b.png")])
    assert got == json.loads((tmp_path / "b.json").read_text()) and (tmp_path / "b.png").stat().st_size > 10_000
    assert sorted(got["recipes"]) == ["dataset", "student_driven=0.5", "student_driven=0.5 distill.anneal_lr=true"]
    assert got["recipes"]["student_driven=0.5 distill.anneal_lr=true"][0]["per_game_recovery"] == {"breakout": 1.25}
    assert got["expert_budget_per_game"] == 1_000_000
    ds = got["recipes"]["dataset"]
    assert [r["transitions_per_game"] for r in ds] == [1024, 2048]
    assert [r["mean_recovery"] for r in ds] == [0.75, 0.875] and [r["games_over_100pct"] for r in ds] == [0, 0]
    assert [r["dataset_transitions_per_game"] for r in ds] == [128, 128]
    sd = got["recipes"]["student_driven=0.5"]
    assert len(sd) == 1 and sd[0]["per_game_recovery"] == {"breakout": 1.125} and sd[0]["games_over_100pct"] == 1
    assert sd[0]["dataset_transitions_per_game"] == 1024 and sd[0]["seeds"] == {"experts": [0, 1], "students": [0]}
    with pytest.raises(SystemExit, match=r"ds1x-seed0\.json is not a --pool result"):
        bench.main(["--budget-study", ds1x, str(tmp_path / "ds1x-seed0.json"), "--out", str(tmp_path / "q.json")])
    again = pooled("again", 1024, None, 0.25)
    with pytest.raises(SystemExit, match=r"two files of recipe dataset at the same budget \(\[1024, 1024"):
        bench.main(["--budget-study", ds1x, again, "--out", str(tmp_path / "q.json")])
    plain = pooled("plain", 1024, 0.5, 1.0, pool=False)[0]
    _, tuned = pooled("tuned", 1024, 0.5, 1.0, overrides=["distill.anneal_lr=true"], pool=False)
    with pytest.raises(SystemExit, match=r"students ran with different config overrides .*tuned-seed1\.json': \['distill"):
        bench.main(["--pool", plain, tuned, "--pool-size", "100", "--out", str(tmp_path / "q.json")])
    other = pooled("other", 4096, None, 0.25, expert_budget=500_000)
    with pytest.raises(SystemExit, match=r"experts were trained for different budgets .*other\.json': 500000"):
        bench.main(["--budget-study", ds1x, other, "--out", str(tmp_path / "q.json")])
    assert not (tmp_path / "q.json").exists()


def test_offline_benchmark_tells_students_from_their_experts_known_answer(tmp_path):
    """The pooled result says which games' students are told apart from their experts at 95%:
    z = (students' mean - expert) / the standard error of the difference, from the
    re-evaluation's Student-t intervals; one experts' seed pooled twice is refused."""
    from scipy import stats

    bench = _script("offline_minatar")
    t = float(stats.t.ppf(0.975, 511))

    def triple(mean, sem):
        return [mean, mean - t * sem, mean + t * sem]

    # two student seeds (20, sem 3) and (10, sem 4): mean 15, variance (9 + 16) / 4; expert 10, sem 0
    two = [{"g": {"student": triple(20, 3), "expert": triple(10, 0)}},
           {"g": {"student": triple(10, 4), "expert": triple(10, 0)}}]
    assert bench.student_vs_expert_z(two, 512)["g"] == pytest.approx(2.0)
    assert bench.student_vs_expert_z([{"g": {"student": triple(7, 0), "expert": triple(7, 0)}}], 512) == {"g": 0.0}

    def result(seed, per_seed):
        return {"experts": f"/c/runs/ppo_experts-seed{seed}/1/experts", "expert_budget_per_game": 1_000_000,
                "student_budget_transitions_per_game": 1024, "machine": "m", "by_size": {"100": {
                    "dataset_transitions_per_game": 128, "reevaluated": {
                        "seeds": [0], "episodes": 512, "mean_recovery": 1.0, "per_seed": [per_seed],
                        "per_game_recovery": {g: v["student"][0] / v["expert"][0] for g, v in per_seed.items()}}}}}
    # z per game, seed 0: a -1.0, b +3.0, c 0 (sem 1 each side: 5 - 5 over sqrt 2); seed 1: a -2.5, b 0, c 0
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(result(0, {"a": {"student": triple(9, 3), "expert": triple(12, 0)},
                                       "b": {"student": triple(13, 1), "expert": triple(10, 0)},
                                       "c": {"student": triple(5, 1), "expert": triple(5, 1)}})))
    b.write_text(json.dumps(result(1, {"a": {"student": triple(7, 2), "expert": triple(12, 0)},
                                       "b": {"student": triple(10, 1), "expert": triple(10, 0)},
                                       "c": {"student": triple(5, 1), "expert": triple(5, 1)}})))
    got = bench.main(["--pool", str(a), str(b), "--pool-size", "100", "--out", str(tmp_path / "p.json")])
    z = [p["per_game_z"] for p in got["per_experts_seed"]]
    assert z[0] == pytest.approx({"a": -1.0, "b": 3.0, "c": 0.0}) and z[1] == pytest.approx({"a": -2.5, "b": 0.0, "c": 0.0})
    assert got["student_vs_expert_at_95pct"] == {"below_expert": ["a"], "above_expert": ["b"], "within_noise": ["c"]}
    with pytest.raises(SystemExit, match=r"share experts' seeds"):
        bench.main(["--pool", str(a), str(a), "--pool-size", "100", "--out", str(tmp_path / "q.json")])
    assert not (tmp_path / "q.json").exists()


def test_greedy_gap_refuses_to_overwrite_units_played_for_other_episodes(tmp_path):
    """--out already holds units played for another --episodes (or is unreadable): refused
    before playing anything, and the file is unchanged."""
    bench = _script("greedy_gap")
    out = tmp_path / "gap.json"
    out.write_text(json.dumps({"episodes": 256, "offline": {"w/n1-seed0": {}}}))
    before = out.read_bytes()
    with pytest.raises(SystemExit, match=r"holds units played for 256 games per game, not --episodes 512"):
        bench.main(["--methods", "--offline", str(tmp_path / "w"), "--episodes", "512", "--out", str(out)])
    assert out.read_bytes() == before
    out.write_text("{not json")
    with pytest.raises(SystemExit, match=r"gap\.json: not a readable result"):
        bench.main(["--methods", "--episodes", "256", "--out", str(out)])
    assert out.read_text() == "{not json"
