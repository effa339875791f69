"""The GPU check (``scripts/gpu_check.sh``) cannot rot on CPU: its fallback runs here at a
tiny size (what needs CUDA says "skipped: no GPU", the rest runs), and its pieces give
known answers: the time limit ends a hung part's whole process group, a CUDA torch install
that reaches no index fails and says so, and the figures it reports come out of
throughput.py's JSON and nvidia-smi's samples as they should."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import load_script, sqlite_store

ROOT = Path(__file__).resolve().parent.parent
STATUSES = {"passed", "failed", "skipped"}


def _check():
    """benchmarks/gpu_check.py as a module (registered first: its dataclasses look it up)."""
    return load_script("benchmarks/gpu_check.py", "gpu_check")


@pytest.mark.ray
def test_the_cpu_fallback_reports_every_part(tmp_path):
    out = tmp_path / "check"
    env = dict(os.environ, PYTHON=sys.executable, MLFLOW_TRACKING_URI=sqlite_store(tmp_path / "mlflow.db"))
    r = subprocess.run(["bash", "scripts/gpu_check.sh", str(out), "--tiny"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads((out / "gpu_check.json").read_text())
    gc = _check()
    assert set(res) >= {"format", "command", "started_at", "wall_s", "budget_s", "tiny", "device", "status",
                        "lines", "parts"}
    assert list(res["parts"]) == list(gc.PARTS) and res["tiny"] and res["status"] == "passed"
    assert res["lines"] == [gc.status_line(n, p) for n, p in res["parts"].items()]
    assert r.stdout.strip().splitlines()[-4:] == res["lines"]  # the same lines close the output
    for name, part in res["parts"].items():
        assert part["status"] in STATUSES and part["seconds"] >= 0, name
    parts = res["parts"]
    env_part = parts["environment"]
    assert env_part["torch"]["version"] == torch.__version__ and env_part["packages"]["ray"]
    if not torch.cuda.is_available():
        assert res["device"] == "cpu (no GPU)"
        assert res["lines"][:2] == ["environment: skipped: no GPU", "gpu_tests: skipped: no GPU"]
    # the main run: its results table, its MLflow run read back, the plan's GPU shares
    main = parts["main_run"]
    assert main["status"] == "passed", main
    assert [row.split()[0] for row in main["results_table"] if row.split()[0] in gc.GAMES] == list(gc.GAMES)
    assert main["mlflow"]["status"] == "FINISHED" and main["mlflow"]["perf"]["perf/iteration_s"] > 0
    if not torch.cuda.is_available():
        assert main["gpu_shares"] == {"teacher": 0.0, "distiller": 0.0}
    assert (next((out / "work" / "runs").glob("*/*/latest.pt"))).stat().st_size > 0  # checkpointed
    # throughput: both precisions, the ratios, a utilisation entry per case
    tp = parts["throughput"]
    assert tp["status"] == "passed", tp
    assert set(tp["byot_vs_cleanrl"]) == {"fp32", "bf16"} and all(tp["byot_vs_cleanrl"][p]["1"] > 0 for p in gc.PRECISIONS)
    assert set(tp["bf16_over_fp32"]["byot"]) == {"1"} and all(tp["rollout_vs_limit"][p] > 0 for p in gc.PRECISIONS)
    assert set(tp["env_steps_per_s"]["limit"]) == {"env", "env_inference"}
    assert list(tp["runs"]) == ["fp32", "bf16"] == [r[0] for r in gc.SIZES["tiny"]["throughput_runs"]]
    bf16 = tp["runs"]["bf16"]["result"]
    assert bf16["settings"]["precision"] == "bf16" and bf16["cleanrl"]["ours"]["precision"] == "bf16"
    cases = [(c["case"], c["samples"]) for c in tp["runs"]["bf16"]["gpu_utilisation"]]
    assert [c for c, _ in cases] == ["cleanrl: ours network", "cleanrl: cleanrl network", "byot: 1 Atari game(s)"]
    assert tp["runs"]["fp32"]["gpu_utilisation"][0]["case"].startswith("limit")
    if not torch.cuda.is_available():
        assert all(n == 0 for _, n in cases)  # no nvidia-smi: no samples, and no error either
    log = (out / "gpu_check.log").read_text()
    assert all(line in log for line in res["lines"]) and "[main_run] [byot_ray] results after" in log


@pytest.mark.subprocess
def test_a_part_past_its_limit_ends_with_its_whole_process_group(tmp_path):
    gc = _check()
    with open(tmp_path / "log", "w") as log:
        t = time.monotonic()
        child = gc.run_child(["bash", "-c", "sleep 300 & echo $!; wait"], 2, log, "hang")
        assert child.timed_out and not child.ok and time.monotonic() - t < 30
    grandchild = int(child.lines[0])
    status = Path(f"/proc/{grandchild}/status")
    gone = not status.exists() or "zombie" in status.read_text()
    assert gone, f"the part's background process {grandchild} outlived its limit"
    assert child.error(2).startswith("timed out after 2 s")


@pytest.mark.subprocess
def test_a_cuda_torch_install_that_reaches_no_index_fails_and_says_so(tmp_path, monkeypatch):
    """Where the GPU machine reaches no package index, the install is reported as failed,
    within its limit, naming what failed (the GPU parts are then skipped, not the check)."""
    gc = _check()
    for key, value in {"PIP_INDEX_URL": "http://127.0.0.1:9/simple", "PIP_EXTRA_INDEX_URL": "",
                       "PIP_FIND_LINKS": "", "PIP_NO_CACHE_DIR": "1", "PIP_CONFIG_FILE": os.devnull}.items():
        monkeypatch.setenv(key, value)
    with open(tmp_path / "log", "w") as log:
        check = gc.Check(out=tmp_path, tiny=True, budget_s=60, log=log)
        check.deadline = time.monotonic() + 60
        got = gc.install_cuda_torch(check, tmp_path / "venv", "2.5.1+cpu", 60)
    assert got["status"] == "failed" and got["spec"] == "torch==2.5.1" and got["seconds"] < 60
    assert got["error"].startswith("pip install torch==2.5.1: exit "), got


def test_status_lines_and_errors_known_answer():
    gc = _check()
    assert gc.status_line("gpu_tests", gc.skipped("no GPU")) == "gpu_tests: skipped: no GPU"
    assert gc.status_line("main_run", gc.failed("exit 2: boom")) == "main_run: failed: exit 2: boom"
    assert gc.status_line("throughput", gc.passed("1.2x")) == "throughput: passed: 1.2x"
    lines = ["Traceback (most recent call last):", '  File "x.py", line 1', "RuntimeError: CUDA out of memory", ""]
    assert gc.last_error(lines) == "RuntimeError: CUDA out of memory"
    assert gc.last_error(["starting", "byot_ray: PlacementError: no node can hold it", "bye"]).startswith("byot_ray: ")
    assert gc.last_error(["just this"]) == "just this" and gc.last_error([]) == "(no output)"


def test_plan_gpu_shares_are_read_from_the_plan_the_run_prints():
    from byot_ray.config import RuntimeConfig
    from byot_ray.runtime.planner import plan_resources

    gc = _check()
    one_gpu = plan_resources([{"CPU": 16.0, "GPU": 1.0}], 2, RuntimeConfig())
    assert gc.plan_gpus(one_gpu.describe()) == (one_gpu.teacher.num_gpus, 0.2) and one_gpu.teacher.num_gpus > 0
    assert gc.plan_gpus(plan_resources([{"CPU": 2.0}], 2, RuntimeConfig()).describe()) == (0.0, 0.0)
    assert gc.plan_gpus("not a plan") is None


def test_results_table_and_utilisation_known_answer():
    gc = _check()
    out = ["[byot_ray] plan", "[byot_ray] results after 128 env steps per game (2 iterations):", "game  score",
           "Breakout  1.5", "", "[byot_ray] run folder x"]
    assert gc.results_table(out) == ["game  score", "Breakout  1.5"] and gc.results_table(["nothing"]) == []
    samples = [(0.0, 10.0, 100.0), (1.0, 30.0, 300.0), (2.0, 50.0, 200.0), (3.0, 90.0, 900.0)]
    assert gc.utilisation(samples, 0.5, 3.0) == {"samples": 2, "util_mean": 40.0, "util_median": 40.0,
                                                 "util_max": 50.0, "memory_max_mib": 300.0}
    assert gc.utilisation([])["util_mean"] is None
    stamped = [(0.0, "[throughput      0s] limit: env, env + inference"), (0.5, "some output"),
               (2.0, "[throughput      2s] byot: 1 Atari game(s)")]
    cases = gc.case_utilisation(stamped, samples, end=4.0)
    assert [(c["case"], c["seconds"], c["samples"], c["util_max"]) for c in cases] == [
        ("limit: env, env + inference", 2.0, 2, 30.0), ("byot: 1 Atari game(s)", 2.0, 2, 90.0)]


def test_throughput_summary_known_answer():
    gc = _check()

    def run(byot1, byot4, loop1, loop4, rollout):
        return {"byot": {"atari": {"1": {"iteration_env_steps_per_s": byot1, "rollout_env_steps_per_s_per_game": rollout},
                                   "4": {"iteration_env_steps_per_s": byot4}}},
                "cleanrl": {"ours": {"env_steps_per_s": loop1}, "side_by_side": {"4": {"aggregate_env_steps_per_s": loop4}}}}

    fp32 = dict(run(100.0, 300.0, 200.0, 400.0, 1000.0),
                limit={"env": {"env_steps_per_s": 5000.0}, "env_inference": {"env_steps_per_s": 2000.0}})
    got = gc.throughput_summary({"fp32": fp32, "bf16": run(150.0, 600.0, 250.0, 500.0, 1500.0)})
    assert got["byot_vs_cleanrl"] == {"fp32": {"1": 0.5, "4": 0.75}, "bf16": {"1": 0.6, "4": 1.2}}
    assert got["bf16_over_fp32"] == {"byot": {"1": 1.5, "4": 2.0}, "cleanrl": {"1": 1.25, "4": 1.25}}
    assert got["env_steps_per_s"]["limit"] == {"env": 5000.0, "env_inference": 2000.0}
    assert got["rollout_vs_limit"] == {"fp32": 0.5, "bf16": 0.75}
    # the bf16 byot sub-run failed: its peer's figures stay, no ratio is invented for it
    partial = gc.throughput_summary({"fp32": fp32, "bf16": {"cleanrl": run(0, 0, 250.0, 500.0, 0)["cleanrl"]}})
    assert partial["byot_vs_cleanrl"]["bf16"] == {} and partial["bf16_over_fp32"]["byot"] == {}
    assert partial["bf16_over_fp32"]["cleanrl"] == {"1": 1.25, "4": 1.25} and "bf16" not in partial["rollout_vs_limit"]


@pytest.mark.subprocess
def test_gpu_marked_tests_skip_saying_no_gpu_without_one():
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU: the gpu tests run")
    r = subprocess.run([sys.executable, "-m", "pytest", "-m", "gpu", "tests/test_gpu.py", "-q", "-rs",
                        "-p", "no:cacheprovider", "-o", "addopts="], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and "5 skipped" in r.stdout and "no GPU" in r.stdout, r.stdout[-2000:]
