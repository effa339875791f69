"""Unreachable services fail fast and by name; secrets stay out of params and files; a
stale Ray session left by a dead ``ray start`` is not joined."""

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from byot_ray.config import load_config
from byot_ray.redaction import redact
from byot_ray.runtime.connect import UnreachableError, host_port, probe
from byot_ray.runtime.tracking import public_config
from conftest import sqlite_store

ROOT = Path(__file__).resolve().parent.parent


def _closed_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(tmp_path, *overrides, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "byot_ray.main", "--config", "configs/smoke.yaml", "--no-progress",
                           f"output_dir={tmp_path / 'runs'}", f"mlflow.tracking_uri={sqlite_store(tmp_path / 'm.db')}",
                           *overrides], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ if env is None else env))


def test_addresses_are_parsed_and_secrets_redacted():
    assert host_port("10.1.2.3:6379", 6379) == ("10.1.2.3", 6379)
    assert host_port("ray://head:10001", 6379) == ("head", 10001)
    assert host_port("https://u:p@mlflow.example", 5000) == ("mlflow.example", 443)
    assert host_port("auto", 6379) is None and host_port("sqlite:///x.db", 5000) is None
    assert redact("https://alice:s3cret@host:5000/path") == "https://alice:***@host:5000/path"
    assert redact("http://host:5000") == "http://host:5000"


def test_a_closed_port_is_refused_within_the_deadline():
    port = _closed_port()
    t = time.perf_counter()
    with pytest.raises(UnreachableError, match=rf"Ray cluster 127\.0\.0\.1:{port} is unreachable"):
        probe(f"127.0.0.1:{port}", "Ray cluster", 2.0, 6379)
    assert time.perf_counter() - t < 5


def test_an_address_that_never_answers_is_refused_within_the_deadline():
    """A port whose listen queue is full drops new connections without a reply (as a
    firewalled host does): the probe gives up at its deadline instead of hanging."""
    import threading

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(0)
        port = server.getsockname()[1]
        fillers = []
        for _ in range(4):  # fill the accept queue (never accepted)
            s = socket.socket()
            s.setblocking(False)
            s.connect_ex(("127.0.0.1", port))
            fillers.append(s)
        errors = []

        def run_probe():
            try:
                probe(f"127.0.0.1:{port}", "Ray cluster", 1.0, 6379)
            except UnreachableError as exc:
                errors.append(str(exc))

        t = time.perf_counter()
        thread = threading.Thread(target=run_probe, daemon=True)
        thread.start()
        thread.join(timeout=10)
        try:
            assert not thread.is_alive(), "the probe did not give up within 10 s"
            assert time.perf_counter() - t < 5
            assert errors and f"Ray cluster 127.0.0.1:{port} is unreachable" in errors[0] and "within 1 s" in errors[0]
        finally:
            for s in fillers:
                s.close()


def test_the_default_connect_deadline_is_at_most_30_s():
    assert 0 < load_config(ROOT / "configs/default.yaml").runtime.connect_timeout_s <= 30
    assert 0 < load_config(ROOT / "configs/smoke.yaml").runtime.connect_timeout_s <= 30


@pytest.mark.subprocess
def test_an_unreachable_ray_address_is_an_error_naming_it(tmp_path):
    port = _closed_port()
    t = time.perf_counter()
    r = _cli(tmp_path, "runtime.connect_timeout_s=3", env=dict(os.environ, RAY_ADDRESS=f"127.0.0.1:{port}"),
             timeout=120)
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert f"Ray cluster 127.0.0.1:{port} is unreachable" in r.stderr and "Traceback" not in r.stderr
    assert time.perf_counter() - t < 60


@pytest.mark.subprocess
def test_an_unreachable_mlflow_server_fails_before_ray_starts(tmp_path):
    port = _closed_port()
    r = _cli(tmp_path, "runtime.connect_timeout_s=3", f"mlflow.tracking_uri=http://bob:pw@127.0.0.1:{port}",
             timeout=120)
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert f"MLflow tracking server http://bob:***@127.0.0.1:{port} is unreachable" in r.stderr
    assert "pw@" not in r.stdout + r.stderr
    assert "plan:" not in r.stdout  # refused before Ray was started


def test_passwords_stay_out_of_mlflow_params_and_the_run_folder(tmp_path):
    cfg = load_config(ROOT / "configs/smoke.yaml", ["runtime.ray_address=ray://u:hunter2@head:10001",
                                                     "mlflow.tracking_uri=https://u:hunter2@mlflow:5000"])
    d = public_config(cfg)
    assert d["runtime"]["ray_address"] == "ray://u:***@head:10001"
    assert d["mlflow"]["tracking_uri"] == "https://u:***@mlflow:5000"
    assert "hunter2" not in yaml.safe_dump(d)
    assert cfg.mlflow.tracking_uri.endswith("hunter2@mlflow:5000")  # the run itself still uses it


@pytest.mark.ray
def test_a_stale_ray_session_file_is_not_joined(tmp_path):
    """After a ``ray start --head`` that died without ``ray stop``, Ray's temp folder still
    names its address; the default run starts its own local Ray instead of hanging."""
    ray_tmp = tempfile.mkdtemp(prefix="byot-st-", dir="/tmp")  # short: AF_UNIX socket paths
    try:
        (Path(ray_tmp) / "ray").mkdir()
        (Path(ray_tmp) / "ray" / "ray_current_cluster").write_text(f"127.0.0.1:{_closed_port()}")
        env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
        r = _cli(tmp_path, "games=[breakout]", "env_steps_per_game=256", env=dict(env, RAY_TMPDIR=ray_tmp),
                 timeout=240)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert "ENS_IQM" in r.stdout
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)


def test_run_names_stay_inside_output_dir():
    from byot_ray.config import ConfigError

    for bad in ("../escape", "/etc", "a/b", ".."):
        with pytest.raises(ConfigError, match="mlflow.run_name: expected a plain name"):
            load_config(ROOT / "configs/smoke.yaml", [f"mlflow.run_name={bad}"])
