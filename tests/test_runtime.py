"""The Ray runtime end to end: real local Ray, real MinAtar / EnvPool, real MLflow store."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
import ray

from byot_ray.algorithms.loop import train
from byot_ray.batches.schema import num_transitions
from byot_ray.config import load_config
from byot_ray.runtime.planner import PlacementError
from conftest import assert_spread_evaluation_is_the_evaluators, kill_the_distiller_once, sqlite_store

ROOT = Path(__file__).resolve().parent.parent
MINATAR = ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]


def _cfg(tmp_path, config="configs/smoke.yaml", *overrides):
    return load_config(ROOT / config, [f"output_dir={tmp_path / 'runs'}",
                                       f"mlflow.tracking_uri={sqlite_store(tmp_path / 'mlflow.db')}",
                                       "runtime.num_cpus=2", *overrides])


def _metric_keys(uri, run_id):
    client = mlflow.tracking.MlflowClient(tracking_uri=uri)
    return client, set(client.get_run(run_id).data.metrics)


@pytest.mark.ray
def test_smoke_run_logs_every_key_for_every_game(tmp_path):
    out = train(_cfg(tmp_path), progress=False)
    client, keys = _metric_keys(out["tracking_uri"], out["mlflow_run_id"])
    for g in MINATAR:
        for key in (f"eval/score/{g}", f"eval/score_ci_low/{g}", f"eval/score_ci_high/{g}", f"eval/ens/{g}",
                    f"train/return/{g}", f"distill/kl/{g}", f"distill/value_loss/{g}", f"distill/agree/{g}"):
            assert key in keys, key
        m = run_metrics = client.get_run(out["mlflow_run_id"]).data.metrics
        assert m[f"eval/score_ci_low/{g}"] <= m[f"eval/score/{g}"] <= m[f"eval/score_ci_high/{g}"]
        assert 0.0 <= m[f"distill/agree/{g}"] <= 1.0
    assert run_metrics["distill/steps"] == 4  # smoke: N_D = 4
    evaluation = json.loads((Path(out["run_dir"]) / "evaluation.json").read_text())
    for g in MINATAR:  # 4 whole games per game: every one ended by game over or the 24-step limit
        assert evaluation["games"][g]["episodes"] == 4 and max(evaluation["games"][g]["lengths"]) <= 24
    assert_spread_evaluation_is_the_evaluators(out["run_dir"], evaluation, "teacher")
    row = out["rows"][0]
    assert row["ci_low"] <= row["eval_score"] <= row["ci_high"]
    for key in ("eval/ens_iqm", "eval/ens_median", "eval/ens_mean", "eval/ens_capped_mean",
                "perf/env_steps_per_s", "perf/finetune_s", "perf/distill_s", "perf/ship_s",
                "perf/bytes_per_transition"):
        assert key in keys, key
    run = client.get_run(out["mlflow_run_id"])
    assert run.info.status == "FINISHED"
    assert run.data.params["ppo.clip"] == "0.2" and run.data.params["suite"] == "minatar5"
    history = client.get_metric_history(out["mlflow_run_id"], "eval/score/breakout")
    assert [m.step for m in history] == [256, 512]  # step = env steps per game
    artifacts = {a.path for a in client.list_artifacts(out["mlflow_run_id"])}
    assert {"config.yaml", "results.csv", "latest.pt"} <= artifacts
    assert out["iterations"] == 2 and out["env_steps_per_game"] == 512
    assert [r["game"] for r in out["rows"]] == MINATAR
    assert set(out["aggregates"]) == {"ens_iqm", "ens_median", "ens_mean", "ens_capped_mean"}
    assert not ray.is_initialized()


@pytest.mark.ray
def test_tiny_atari_run_end_to_end(tmp_path):
    cfg = _cfg(tmp_path, "configs/atari40.yaml", "games=[Pong, Breakout]", "env_steps_per_game=128",
               "envs.num_envs=4", "envs.eval_num_envs=2", "ppo.horizon=16", "finetune.updates=2",
               "distill.steps=2", "distill.minibatches=4", "eval.episodes=2", "eval.every_iterations=1",
               "envs.atari_train.max_episode_steps=20",  # so training episodes end (truncated)
               "envs.atari_eval.max_episode_steps=50",  # and evaluation games too
               "mlflow.report=false",  # the switch: no report at the end (tests/test_report.py has one)
               "distill.loader=ray_data")  # its tasks need a CPU the plan leaves outside (else: a hang)
    out = train(cfg, progress=False)
    assert out["report_dir"] is None and not (Path(out["run_dir"]) / "report").exists()
    client, keys = _metric_keys(out["tracking_uri"], out["mlflow_run_id"])
    for g in ("Pong", "Breakout"):
        assert {f"eval/score/{g}", f"eval/hns/{g}", f"train/return/{g}", f"distill/kl/{g}",
                f"distill/value_loss/{g}"} <= keys
    assert "eval/hns_iqm" in keys
    bpt = client.get_metric_history(out["mlflow_run_id"], "perf/bytes_per_transition")[-1].value
    assert bpt < 28_224  # frames shipped once, not as 4-frame stacks
    assert out["env_steps_per_game"] == 128


@pytest.mark.ray
def test_a_plan_larger_than_the_cluster_fails_fast(tmp_path):
    cfg = _cfg(tmp_path, "configs/smoke.yaml", "runtime.teacher_cpus=4")
    t = time.perf_counter()
    with pytest.raises(PlacementError, match=r"needs 2[0-9.]* CPUs but the cluster has 2"):
        train(cfg, progress=False)
    assert time.perf_counter() - t < 30
    assert not ray.is_initialized()


@pytest.mark.subprocess
def test_cli_reports_a_bad_config_value():
    r = subprocess.run([sys.executable, "-m", "byot_ray.main", "--config", "configs/smoke.yaml",
                        "ppo.clip=-1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "ppo.clip" in r.stderr
    r = subprocess.run([sys.executable, "-m", "byot_ray.main", "--config", "configs/smoke.yaml",
                        "games=[brekout]"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "breakout" in r.stderr


@pytest.mark.ray
def test_a_crashed_teacher_is_restarted_and_its_task_retried(tmp_path):
    from byot_ray.algorithms.byot import BYOT
    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.learning.models import build_model
    from byot_ray.runtime.actors import Actors
    from byot_ray.runtime.connect import alive_nodes
    from byot_ray.runtime.planner import plan_resources, reserve

    cfg = _cfg(tmp_path)
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")
    try:
        shape = ModelShape((10, 10, 10), 6, 1)
        plan = plan_resources(alive_nodes(), 1, cfg.runtime)
        actors = Actors(cfg, ["breakout"], shape, plan, reserve(plan, 60), tag="byot_ray-teacher-test",
                        algorithm=BYOT)
        actor = actors.per_game[0]  # the teacher as a run places it, with the run's restart options
        ray.get(actor.ping.remote())
        student = build_model("minatar_cnn", (10, 10, 10), 6).state_dict()
        # 50 updates: ~5 s on 2 cores (~0.1 s an update), so the kill at 1 s falls mid-phase
        metrics_ref, table_ref = actor.finetune.options(num_returns=2).remote(student, 50)
        time.sleep(1.0)
        ray.kill(actor, no_restart=False)  # the worker process dies mid-phase
        metrics = ray.get(metrics_ref, timeout=180)
        assert metrics["env_steps"] == 50 * 16 * 8 and num_transitions(ray.get(table_ref)) == 16 * 8
        # the phase ran again, whole, on the restarted actor (a phase done before the kill: 0 here)
        assert ray.get(actor.env_steps.remote()) == 50 * 16 * 8
    finally:
        ray.shutdown()


@pytest.mark.parametrize("role", ["teacher", "collector", "expert"])
def test_a_games_own_network_depends_on_its_seed_alone(tmp_path, role):
    """Single-game experts train from the per-game actor's own initialisation: the same
    seed gives the same network whatever the process's RNG did before (a Ray worker is not
    a fresh process), whichever role plays the game; another seed gives another network."""
    import torch

    from byot_ray.config import to_dict
    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.runtime.collector import RolloutCollector
    from byot_ray.runtime.expert import ExpertLearner
    from byot_ray.runtime.teacher import Teacher

    cls = {"teacher": Teacher, "collector": RolloutCollector, "expert": ExpertLearner}[role]
    cfg, shape = to_dict(_cfg(tmp_path)), ModelShape((10, 10, 10), 6, 1)
    torch.manual_seed(123)
    a = cls("breakout", 0, cfg, shape, 7, 1).weights()
    torch.rand(1000)  # the global RNG moved on
    b = cls("breakout", 0, cfg, shape, 7, 1).weights()
    c = cls("breakout", 0, cfg, shape, 8, 1).weights()
    t = Teacher("breakout", 0, cfg, shape, 7, 1).weights()
    assert all(torch.equal(a[k], b[k]) and torch.equal(a[k], t[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


# The driver for the test below: BYOT whose distiller is killed after the first checkpoint,
# just before the second distillation, and which waits until Ray has
# restarted it empty, so that the distillation call reaches the fresh actor and fails with
# StudentLost (conftest.kill_the_distiller_once). Iteration 1 is checkpointed by then.
_KILL_THE_DISTILLER_THEN_RUN = kill_the_distiller_once("self.run.state.iteration >= 1") + """
from byot_ray import main
sys.exit(main.cli(sys.argv[1:]))
"""


@pytest.mark.ray
def test_a_crashed_distiller_is_restored_counted_and_said(tmp_path):
    """Killed after the first checkpoint: the distiller is reloaded from it; the run
    finishes, and the fault is counted in MLflow (``fault/distiller_restores``) and said,
    with no step missing or logged twice. The distillation call that fails (StudentLost)
    fails in both of its returns; the weights return, never fetched, used to be reported by
    Ray as an "Unhandled error ... StudentLost" traceback on stderr when it was dropped
    (``algorithms.base.get_outputs``). (A teacher's faults, kill -9 and a lost node:
    tests/test_cluster.py.)"""
    store = sqlite_store(tmp_path / 'mlflow.db')
    r = subprocess.run([sys.executable, "-c", _KILL_THE_DISTILLER_THEN_RUN, "--config", "configs/smoke.yaml",
                        "--no-progress", f"output_dir={tmp_path / 'runs'}", f"mlflow.tracking_uri={store}",
                        "runtime.num_cpus=2", "env_steps_per_game=768", "eval.every_iterations=5",
                        "games=[breakout, asterix]", "mlflow.report=false"],
                       cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "[test] the distiller was killed and restarted" in r.stdout
    assert "the central actor failed (RayTaskError(StudentLost))" in r.stdout  # the path under test
    assert "restoring the last checkpoint" in r.stdout and "restores so far: 1" in r.stdout
    assert "Unhandled error" not in r.stderr and "StudentLost" not in r.stderr, r.stderr[-3000:]
    client = mlflow.tracking.MlflowClient(tracking_uri=store)
    run = client.search_runs([client.get_experiment_by_name("byot_ray_smoke").experiment_id])[0]
    assert run.info.status == "FINISHED"
    assert run.data.metrics["fault/distiller_restores"] == 1
    for key in ("perf/iteration_s", "distill/kl/breakout", "train/return/asterix"):  # no gap, no step twice
        steps = [m.step for m in client.get_metric_history(run.info.run_id, key)]
        assert sorted(steps) == [256, 512, 768], (key, steps)


def _kill_at_checkpoint(proc, runs: Path, iteration: int) -> Path:
    """SIGKILL the driver and everything it started (its process group) as soon as a
    checkpoint of ``iteration`` is written; the checkpoint's path."""
    import torch

    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        for ckpt in runs.glob("*/*/latest.pt"):
            try:
                if torch.load(ckpt, weights_only=True)["iteration"] == iteration:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=30)
                    return ckpt
            except Exception:  # replaced while being read
                pass
        time.sleep(0.05)
    raise AssertionError(f"no iteration-{iteration} checkpoint appeared")


@pytest.mark.ray
def test_a_killed_driver_resumes_twice_and_no_step_or_evaluation_is_lost_or_logged_twice(tmp_path):
    """The same command resumes a killed run (SIGKILL to the driver's process group) into
    the same run folder and MLflow run, twice: (1) killed right after the iteration-2
    checkpoint, while that iteration's overlapped evaluation runs: the resumed run evaluates
    the checkpointed student at that step; before that, resuming against an MLflow store
    that lacks the run is refused by name; (2) killed after the iteration-4 checkpoint with
    latest.pt lost (as if the crash had hit the rotation): it resumes from previous.pt
    (iteration 3) and re-runs iteration 4 without logging its step a second time."""
    runs = tmp_path / "runs"
    store = sqlite_store(tmp_path / "mlflow.db")
    args = [sys.executable, "-m", "byot_ray.main", "--config", "configs/smoke.yaml", "--no-progress",
            f"output_dir={runs}", "runtime.num_cpus=2", "env_steps_per_game=1280", "eval.every_iterations=2",
            "games=[breakout, asterix]", "mlflow.report=false"]
    first = subprocess.Popen([*args, f"mlflow.tracking_uri={store}"], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    run_dir = _kill_at_checkpoint(first, runs, 2).parent
    assert not (run_dir / "DONE").exists()

    other = subprocess.run([*args, f"mlflow.tracking_uri={sqlite_store(tmp_path / 'other.db')}"], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
    assert other.returncode == 2 and "does not hold" in other.stderr and "Traceback" not in other.stderr

    with open(tmp_path / "second.log", "w") as log:
        second = subprocess.Popen([*args, f"mlflow.tracking_uri={store}"], cwd=ROOT, stdout=log,
                                  stderr=subprocess.STDOUT, text=True, start_new_session=True)
        _kill_at_checkpoint(second, runs, 4).unlink()  # latest.pt lost with the crash
    said = (tmp_path / "second.log").read_text()
    assert "resuming" in said and "re-running the evaluation at 512 steps/game" in said, said[-3000:]

    r = subprocess.run([*args, f"mlflow.tracking_uri={store}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "resuming from previous.pt" in r.stdout and "at iteration 3" in r.stdout
    assert "logged before the crash" in r.stdout
    assert (run_dir / "DONE").exists()  # the same run folder was continued
    client = mlflow.tracking.MlflowClient(tracking_uri=store)
    found = client.search_runs([client.get_experiment_by_name("byot_ray_smoke").experiment_id])
    assert len(found) == 1 and found[0].info.status == "FINISHED"  # the same MLflow run
    for key in ("perf/iteration_s", "train/return/breakout", "train/return/asterix"):
        steps = [m.step for m in client.get_metric_history(found[0].info.run_id, key)]
        assert sorted(steps) == [256, 512, 768, 1024, 1280], (key, steps)  # no gap, no step twice
    for key in ("eval/score/breakout", "eval/score/asterix"):
        steps = [m.step for m in client.get_metric_history(found[0].info.run_id, key)]
        assert sorted(steps) == [512, 1024, 1280], (key, steps)
