"""Job submission for real: a head started with ``ray start --head`` on loopback ports,
``ray job submit --working-dir .`` of the smoke run, with Ray's default authentication
(Ray 2.61 turns token auth on: the token from ``ray get-auth-token --generate``) and with
``RAY_AUTH_MODE=token`` and a token made here, which a client without it, with a wrong
one or with auth off cannot get past; the head is stopped by its PID."""

import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mlflow
import pytest
from conftest import sqlite_store, starts_ray

ROOT = Path(__file__).resolve().parent.parent
RAY = str(Path(sys.executable).parent / "ray")
pytestmark = pytest.mark.ray  # every test here starts a Ray cluster


def _submit_args(dashboard, *entrypoint):
    return [RAY, "job", "submit", "--address", f"http://127.0.0.1:{dashboard}", "--working-dir", ".", "--", *entrypoint]


def _submit(env, dashboard, *entrypoint, timeout=300):
    return subprocess.run(_submit_args(dashboard, *entrypoint), cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _submit_at_once(envs: dict, dashboard, *entrypoint, timeout=60) -> dict:
    """One submission per environment, all started together (each is a ``ray`` CLI start of
    a few seconds): {name: (exit code, stdout, stderr)}."""
    procs = {name: subprocess.Popen(_submit_args(dashboard, *entrypoint), cwd=ROOT, env=env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE) for name, env in envs.items()}
    out = {}
    for name, proc in procs.items():
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        finally:
            proc.kill()
        out[name] = (proc.returncode, stdout, stderr)
    return out


# A job entrypoint that joins the cluster as byot_ray does ($RAY_ADDRESS, set by Ray for a job's driver).
_JOIN_AND_SAY = """
import os, ray
from byot_ray.config import load_config
from byot_ray.runtime.connect import connect_ray
assert os.environ.get("RAY_ADDRESS"), "Ray set no RAY_ADDRESS for the job's driver"
assert connect_ray(load_config("configs/smoke.yaml")) is False  # joined, did not start one
print(f"joined the cluster: {int(ray.cluster_resources()['CPU'])} CPUs")
"""


@pytest.mark.parametrize("auth", ["default", "token"])
def test_ray_job_submit_runs_the_smoke_config(tmp_path, auth, free_ports):
    """``ray job submit`` against a head started here, under Ray's default auth (the token
    in ~/.ray/auth_token) and under an explicit RAY_AUTH_TOKEN: the job's driver joins the
    cluster through ``$RAY_ADDRESS``; with the token, the smoke run finishes as a job,
    logs to MLflow and leaves the cluster running, and wrong or missing tokens are refused."""
    tmp = Path(tempfile.mkdtemp(prefix="byot-js-", dir="/tmp"))  # short: AF_UNIX socket paths
    home = tmp / "home"  # a fresh ~/.ray: no token from earlier runs on this machine
    home.mkdir()
    token = secrets.token_hex(32)
    base = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_AUTH", "RAY_ADDRESS"))}
    base.update(HOME=str(home), RAY_TMPDIR=str(tmp), PATH=f"{Path(sys.executable).parent}:{base['PATH']}")
    if auth == "token":  # RAY_AUTH_MODE=token and a token this test makes, given to head and client
        head_env = dict(base, RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=token)
    else:  # Ray's default (2.61: token auth on), with the token in ~/.ray/auth_token as its docs say
        head_env = base
        subprocess.run([RAY, "get-auth-token", "--generate"], env=base, capture_output=True, check=True, timeout=60)
    # the agent's port too: another Ray on this machine (a benchmark, a user's cluster) holds
    # the default 52365, and a head whose agent cannot bind it never accepts a job
    port, dashboard, agent = free_ports(3)
    head = subprocess.Popen([RAY, "start", "--head", "--block", "--num-cpus=2", f"--port={port}",
                             "--node-ip-address=127.0.0.1", "--dashboard-host=127.0.0.1",
                             f"--dashboard-port={dashboard}", f"--dashboard-agent-listen-port={agent}",
                             "--include-dashboard=true", "--disable-usage-stats"],
                            cwd=ROOT, env=head_env, stdout=open(tmp / "head.log", "w"), stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        client = dict(base, RAY_AUTH_TOKEN=token) if auth == "token" else base
        deadline = time.time() + 240  # the Jobs API comes up slowly on a loaded 2-core machine
        while _submit(client, dashboard, "true", timeout=60).returncode != 0:
            assert time.time() < deadline and head.poll() is None, (tmp / "head.log").read_text()[-3000:]
            time.sleep(0.5)  # each try is a CLI start of a few seconds already
        if auth == "token":
            refused = _submit_at_once({"no token": base, "a wrong token": dict(base, RAY_AUTH_TOKEN=secrets.token_hex(32)),
                                       "auth off on the client": dict(base, RAY_AUTH_MODE="disabled")},
                                      dashboard, "python", "-c", "print('should not run')")
            for name, (code, stdout, stderr) in refused.items():
                assert code != 0, f"a submission with {name} was accepted"
                assert "should not run" not in stdout and "AuthenticationError" in stderr, (name, stderr[-1500:])
        if auth == "default":  # a job's driver joins the cluster under Ray's default auth (the run: below)
            r = _submit(client, dashboard, "python", "-c", _JOIN_AND_SAY)
            assert r.returncode == 0 and "joined the cluster: 2 CPUs" in r.stdout, r.stdout[-3000:] + r.stderr[-3000:]
            return
        store = sqlite_store(tmp_path / 'm.db')
        r = _submit(client, dashboard, "python", "-m", "byot_ray.main", "--config", "configs/smoke.yaml", "--no-progress",
                    "games=[breakout, asterix]", f"output_dir={tmp_path / 'runs'}", f"mlflow.tracking_uri={store}")
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert "succeeded" in r.stdout + r.stderr
        assert "results after 512 env steps per game (2 iterations)" in r.stdout and "ENS_IQM" in r.stdout
        runs = mlflow.tracking.MlflowClient(store).search_runs(
            [mlflow.tracking.MlflowClient(store).get_experiment_by_name("byot_ray_smoke").experiment_id])
        assert len(runs) == 1 and runs[0].info.status == "FINISHED"
        assert {"eval/ens_iqm", "eval/score/breakout", "train/return/asterix"} <= set(runs[0].data.metrics)
        # the run joined the cluster named by $RAY_ADDRESS (set by Ray for a job's driver) and left it running
        assert head.poll() is None and _submit(client, dashboard, "true", timeout=60).returncode == 0
    finally:
        _kill_everything_of(head, tmp)
        shutil.rmtree(tmp, ignore_errors=True)


def _kill_everything_of(head, tmp):
    """Kill -9 the head's process group (what `ray start` started: a SIGTERM makes it shut
    down gracefully, ~33 s), then any process left whose environment or command line names
    this test's folder (a job's driver runs in a session of its own)."""
    try:
        os.killpg(head.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    head.wait(timeout=60)
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            names_tmp = str(tmp).encode() in (proc / "environ").read_bytes() + (proc / "cmdline").read_bytes()
        except OSError:  # gone, or not ours to read
            continue
        if names_tmp:
            try:
                os.kill(int(proc.name), signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_a_three_node_cluster_spreads_teachers_and_matches_one_node(tmp_path):
    """Three local nodes of 1 CPU each: the two teachers land on different nodes (their
    node ids), and the run ends with the same results and the same final weights as on
    one 3-CPU node for the same seed (actor sizes and torch threads set equal)."""
    import importlib.util

    import ray
    import torch
    from ray.cluster_utils import Cluster
    from ray.util.state import list_actors

    from byot_ray.algorithms.loop import train
    from byot_ray.config import load_config

    spec = importlib.util.spec_from_file_location("determinism", ROOT / "benchmarks" / "determinism.py")
    det = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(det)
    common = ["games=[breakout, asterix]", "runtime.teacher_cpus=1", "runtime.distiller_cpus=0.5",
              "runtime.evaluator_cpus=0.5", "runtime.torch_threads=1", f"mlflow.tracking_uri={sqlite_store(tmp_path / 'm.db')}"]
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        for _ in range(2):
            cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        multi = train(load_config(ROOT / "configs/smoke.yaml", [*common, f"output_dir={tmp_path / 'multi'}",
                                                                f"runtime.ray_address={cluster.address}"]), progress=False)
        assert ray.is_initialized()  # joined, not started: the cluster outlives the run
        nodes = {a.name: a.node_id for a in list_actors(filters=[("state", "=", "DEAD")], limit=1000)
                 if a.name in ("teacher:breakout", "teacher:asterix")}
        assert len(nodes) == 2 and len(set(nodes.values())) == 2, nodes
    finally:
        ray.shutdown()
        cluster.shutdown()
    single = train(load_config(ROOT / "configs/smoke.yaml", [*common, f"output_dir={tmp_path / 'single'}",
                                                             "runtime.num_cpus=3"]), progress=False)
    assert multi["rows"] == single["rows"] and multi["iterations"] == single["iterations"] == 2
    digests = [det.weights_digest(torch.load(Path(out["run_dir"]) / "latest.pt", weights_only=True)["student"])
               for out in (multi, single)]
    assert digests[0] == digests[1]


# ---------------------------------------------------------------- faults on a multi-node cluster

_FAULT_RUN = ["--config", "configs/smoke.yaml", "--no-progress", "games=[breakout, asterix]",
              "env_steps_per_game=1024", "eval.every_iterations=3", "runtime.teacher_cpus=1",
              "runtime.distiller_cpus=0.5", "runtime.evaluator_cpus=0.5", "runtime.torch_threads=1",
              "mlflow.report=false"]


def _checkpointed_iteration(tmp_path) -> int:
    import torch

    for ckpt in (tmp_path / "runs").glob("*/*/latest.pt"):
        try:
            return torch.load(ckpt, weights_only=True)["iteration"]
        except Exception:  # replaced while being read
            pass
    return 0


def _wait_for(predicate, what, timeout=240, proc=None):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the run ended before {what}: {proc.stdout.read()[-3000:]}")
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _teacher(name):
    from ray.util.state import list_actors

    found = [a for a in list_actors(filters=[("name", "=", name)], limit=100, detail=True)]
    return max(found, key=lambda a: a.state == "ALIVE") if found else None


def _steps(client, run_id, key):
    return [m.step for m in sorted(client.get_metric_history(run_id, key), key=lambda m: m.step)]


@pytest.fixture
@starts_ray
def worker_nodes():
    """A head with no CPU (it holds no actor, so any teacher's node can go) and 1-CPU
    workers added by the test; the test process is connected (for the state API)."""
    import ray
    from ray.cluster_utils import Cluster

    # A lost node is noticed by Ray's health checks: every 1 s, dead after 3 misses (Ray's
    # default, 3 s x 5, spends ~15 s of each lost-node phase waiting)
    checks = {"health_check_period_ms": 1000, "health_check_timeout_ms": 2000, "health_check_failure_threshold": 3}
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "_system_config": checks})
    try:
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()


def _start(cluster, tmp_path, workers, *extra):
    import ray

    nodes = [cluster.add_node(num_cpus=1) for _ in range(workers)]
    cluster.wait_for_nodes()
    if not ray.is_initialized():
        ray.init(address=cluster.address, logging_level="ERROR")
    args = [sys.executable, "-m", "byot_ray.main", *_FAULT_RUN, f"output_dir={tmp_path / 'runs'}",
            f"mlflow.tracking_uri={sqlite_store(tmp_path / 'mlflow.db')}", f"runtime.ray_address={cluster.address}", *extra]
    return nodes, args


def test_a_killed_teacher_a_lost_node_and_one_with_no_room_left_cost_no_step(tmp_path, worker_nodes):
    """Four 1-CPU workers, three of them reserved (two teachers, distiller + evaluator).
    After the first checkpoint the breakout teacher's worker process is killed (kill -9);
    after the second, the node holding the asterix teacher is removed: Ray restarts the one
    in place and places the other on the spare node, and both phases are retried. After the
    third, asterix's new node goes too, and now no node can take it: the run says it is
    waiting, stops after runtime.node_wait_s with how to resume (exit 3); with a node added,
    the same command continues it in the same MLflow run to the end, and MLflow's step axis
    has every iteration once."""
    nodes, args = _start(worker_nodes, tmp_path, 4, "runtime.node_wait_s=5")
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for(lambda: _checkpointed_iteration(tmp_path) >= 1, "the first checkpoint", proc=proc)
        victim = _teacher("teacher:breakout")
        os.kill(victim.pid, signal.SIGKILL)
        _wait_for(lambda: _checkpointed_iteration(tmp_path) >= 2, "the second checkpoint", proc=proc)
        lost = _teacher("teacher:asterix").node_id
        worker_nodes.remove_node(next(n for n in nodes if n.node_id == lost), allow_graceful=False)
        _wait_for(lambda: _checkpointed_iteration(tmp_path) >= 3, "the third checkpoint", proc=proc)
        moved = _teacher("teacher:asterix").node_id
        assert moved != lost  # placed on the spare node
        worker_nodes.remove_node(next(n for n in nodes if n.node_id == moved), allow_graceful=False)
        t = time.time()
        out, _ = proc.communicate(timeout=400)
    finally:
        proc.kill()
    assert proc.returncode == 3, out[-4000:]
    assert "the breakout actor was restarted by Ray" in out and "the asterix actor was restarted by Ray" in out
    assert "waiting up to 5 s (runtime.node_wait_s)" in out
    assert "NodeLost: no node took the lost actors within runtime.node_wait_s=5 s" in out
    assert "run the same command again to resume" in out
    assert time.time() - t < 5 + 90  # the node's death is noticed, then 5 s of waiting
    stopped_at = _checkpointed_iteration(tmp_path)
    worker_nodes.add_node(num_cpus=1)
    worker_nodes.wait_for_nodes()
    r = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "resuming" in r.stdout
    client = mlflow.tracking.MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("byot_ray_smoke").experiment_id])
    assert len(runs) == 1 and runs[0].info.status == "FINISHED" and stopped_at >= 3
    run_id = runs[0].info.run_id
    for key in ("train/return/breakout", "train/return/asterix", "perf/iteration_s"):
        assert _steps(client, run_id, key) == [256, 512, 768, 1024], key  # no gap, no duplicate
    restarts = {m.step: m.value for m in client.get_metric_history(run_id, "fault/teacher_restarts")}
    assert restarts[768] == 2 and runs[0].data.metrics["fault/distiller_restores"] == 0


def test_teachers_sized_per_node_are_placed_by_ray_or_fall_back_to_equal(worker_nodes):
    """Nodes of 4 and 3 CPUs, two teachers: equal whole-CPU teachers (2 each) would leave
    a CPU over; sized per node (2 and 3) the plan reserves all 7, and Ray places it. A
    sized plan Ray cannot place falls back, said, to every teacher equal."""
    import ray
    from ray.util.placement_group import placement_group_table, remove_placement_group

    from byot_ray.config import RuntimeConfig
    from byot_ray.runtime.connect import alive_nodes
    from byot_ray.runtime.planner import ActorResources, Plan, plan_resources, reserve_plan

    for cpus in (4, 3):
        worker_nodes.add_node(num_cpus=cpus)
    worker_nodes.wait_for_nodes()
    ray.init(address=worker_nodes.address, logging_level="ERROR")
    plan = plan_resources(alive_nodes(), 2, RuntimeConfig())
    assert sorted(t.num_cpus for t in plan.teachers) == [2.0, 3.0] and plan.teacher.num_cpus == 2.0, plan.notes
    pg, used = reserve_plan(plan, 30)
    assert used is plan
    table = placement_group_table(pg)
    assert table["state"] == "CREATED" and len(set(table["bundles_to_node_id"].values())) == 2
    assert ray.available_resources().get("CPU", 0.0) == 0.0  # all 7 reserved
    remove_placement_group(pg)
    said = []
    too_big = Plan(ActorResources(2.0, 0.0, 2), plan.distiller, plan.evaluator, 2, 7.0, 0.0, [],
                   per_teacher=[ActorResources(3.0, 0.0, 3)] * 2)  # 8 CPUs: Ray never places it
    pg, used = reserve_plan(too_big, 5, said.append)
    assert used.per_teacher is None and used.teacher.num_cpus == 2.0
    assert said == ["Ray did not place the teachers sized per node; every teacher takes 2 CPU"]
    assert placement_group_table(pg)["state"] == "CREATED"
    remove_placement_group(pg)
