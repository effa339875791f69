"""Job submission for real: a head started with ``ray start --head`` on loopback ports,
``ray job submit --working-dir .`` of the smoke run, with Ray's default authentication
(Ray 2.61 turns token auth on: the token from ``ray get-auth-token --generate``) and with
``RAY_AUTH_MODE=token`` and a token made here, which a client without it, with a wrong
one or with auth off cannot get past; the head is stopped by its PID."""

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mlflow
import pytest

ROOT = Path(__file__).resolve().parent.parent
RAY = str(Path(sys.executable).parent / "ray")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _submit(env, dashboard, *entrypoint, timeout=300):
    return subprocess.run([RAY, "job", "submit", "--address", f"http://127.0.0.1:{dashboard}", "--working-dir", ".",
                           "--", *entrypoint], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("auth", ["default", "token"])
def test_ray_job_submit_runs_the_smoke_config(tmp_path, auth):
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
    port, dashboard = _free_port(), _free_port()
    head = subprocess.Popen([RAY, "start", "--head", "--block", "--num-cpus=2", f"--port={port}",
                             "--node-ip-address=127.0.0.1", "--dashboard-host=127.0.0.1",
                             f"--dashboard-port={dashboard}", "--include-dashboard=true", "--disable-usage-stats"],
                            cwd=ROOT, env=head_env, stdout=open(tmp / "head.log", "w"), stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        client = dict(base, RAY_AUTH_TOKEN=token) if auth == "token" else base
        deadline = time.time() + 240  # the Jobs API comes up slowly on a loaded 2-core machine
        while _submit(client, dashboard, "true", timeout=60).returncode != 0:
            assert time.time() < deadline and head.poll() is None, (tmp / "head.log").read_text()[-3000:]
            time.sleep(2)
        if auth == "token":
            for name, env in [("no token", base), ("a wrong token", dict(base, RAY_AUTH_TOKEN=secrets.token_hex(32))),
                              ("auth off on the client", dict(base, RAY_AUTH_MODE="disabled"))]:
                r = _submit(env, dashboard, "python", "-c", "print('should not run')", timeout=60)
                assert r.returncode != 0, f"a submission with {name} was accepted"
                assert "should not run" not in r.stdout and "AuthenticationError" in r.stderr, (name, r.stderr[-1500:])
        store = f"sqlite:///{tmp_path / 'm.db'}"
        r = _submit(client, dashboard, "python", "-m", "byot_ray.main", "--config", "configs/smoke.yaml", "--no-progress",
                    "games=[breakout, asterix]", f"output_dir={tmp_path / 'runs'}", f"mlflow.tracking_uri={store}")
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert "succeeded" in r.stdout + r.stderr
        assert "results after 512 env steps per game (2 iterations)" in r.stdout and "ENS_IQM" in r.stdout
        runs = mlflow.tracking.MlflowClient(store).search_runs(
            [mlflow.tracking.MlflowClient(store).get_experiment_by_name("byot_ray_smoke").experiment_id])
        assert len(runs) == 1 and runs[0].info.status == "FINISHED"
        assert {"eval/ens_iqm", "eval/score/breakout", "train/return/asterix"} <= set(runs[0].data.metrics)
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):  # the head's process group: what this test started
            try:
                os.killpg(head.pid, sig)  # (Ray's GCS can outlive `ray start` on SIGTERM)
            except ProcessLookupError:
                break
            try:
                head.wait(timeout=60)
            except subprocess.TimeoutExpired:
                pass
            time.sleep(2)
        shutil.rmtree(tmp, ignore_errors=True)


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
              "runtime.evaluator_cpus=0.5", "runtime.torch_threads=1", f"mlflow.tracking_uri=sqlite:///{tmp_path / 'm.db'}"]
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
