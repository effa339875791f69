"""A run seen from Ray's side: its ``byot_*`` metrics in the node's Prometheus export, and
the dashboard's address (and how to get its token) said once, the token never."""

import time
import urllib.error
import urllib.request
from pathlib import Path

import mlflow
import pytest
import ray
from prometheus_client.parser import text_string_to_metric_families

from byot_ray.algorithms.loop import train
from byot_ray.config import load_config
from byot_ray.runtime.connect import dashboard_hint, token_auth_on
from byot_ray.runtime.dashboard_metrics import PHASE_KEYS
from conftest import sqlite_store

ROOT = Path(__file__).resolve().parents[1]
GAMES = ["breakout", "freeway"]  # two of smoke.yaml's five: the same code, a shorter run


def _scrape(port: int, headers: dict) -> dict[str, list]:
    """Prometheus family name -> its samples, from the node's metrics export."""
    req = urllib.request.Request(f"http://127.0.0.1:{port}/metrics", headers=headers)
    body = urllib.request.urlopen(req, timeout=10).read().decode()
    return {f.name: f.samples for f in text_string_to_metric_families(body)}


def _by_tag(samples, tag: str) -> dict[str, float]:
    return {s.labels[tag]: s.value for s in samples if tag in s.labels}


@pytest.mark.ray
def test_a_run_exports_byot_metrics_and_says_where_the_dashboard_is(tmp_path, capsys, free_ports):
    from ray._raylet import AuthenticationTokenLoader

    port, dashboard_port = free_ports(2)
    # The test starts Ray (the run joins it, connect_ray leaves it up), so the run's metrics
    # can be scraped after train() returns. Metrics are reported every 1 s instead of 10 s.
    ctx = ray.init(address="local", num_cpus=2, include_dashboard=True, dashboard_host="127.0.0.1",
                   dashboard_port=dashboard_port, _metrics_export_port=port, logging_level="WARNING",
                   runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}},
                   _system_config={"metrics_report_interval_ms": 1000})
    try:
        assert ctx.dashboard_url
        cfg = load_config(ROOT / "configs/smoke.yaml", [f"output_dir={tmp_path / 'runs'}",
                                                        f"mlflow.tracking_uri={sqlite_store(tmp_path / 'mlflow.db')}",
                                                        "runtime.num_cpus=2", "runtime.include_dashboard=true",
                                                        "mlflow.report=false", f"games=[{', '.join(GAMES)}]"])
        out = train(cfg, progress=False)
        captured = capsys.readouterr()
        printed = captured.out
        auth = token_auth_on()  # a local Ray 2.61 has it unless RAY_AUTH_MODE=disabled
        loader = AuthenticationTokenLoader.instance()
        token = loader.get_raw_token(ignore_auth_mode=True) if auth else None
        headers = loader.get_token_for_http_header(ignore_auth_mode=True) if auth else {}

        # the dashboard's address once and, with token auth, how to get the token, never the token
        hints = [line for line in printed.splitlines() if "Ray dashboard:" in line]
        assert len(hints) == 1, printed
        assert f"http://{ctx.dashboard_url}" in hints[0]
        if auth:
            assert token and len(token) >= 16
            assert "ray get-auth-token" in hints[0]
            assert token not in printed and token not in captured.err
            client = mlflow.tracking.MlflowClient(out["tracking_uri"])
            run = client.get_run(out["mlflow_run_id"])
            for value in [*run.data.params.values(), *run.data.tags.values()]:
                assert token not in value
            with pytest.raises(urllib.error.HTTPError, match="401"):  # the metrics export wants it too
                _scrape(port, {})

        assert out["env_steps_per_game"] == 512  # smoke: 2 iterations x 256
        run = mlflow.tracking.MlflowClient(out["tracking_uri"]).get_run(out["mlflow_run_id"])
        m = run.data.metrics  # each key's last value, as the gauges hold it
        want = {"ray_byot_env_steps_1": ("game", {g: float(out["env_steps_per_game"]) for g in GAMES}),
                "ray_byot_train_return_1": ("game", {g: m[f"train/return/{g}"] for g in GAMES}),
                "ray_byot_distill_kl_1": ("game", {g: m[f"distill/kl/{g}"] for g in GAMES}),
                "ray_byot_phase_seconds_1": ("phase", {p: m[k] for k, p in PHASE_KEYS.items()})}
        deadline = time.monotonic() + 30
        while True:  # the driver's last values reach the export within a report interval or two
            families = _scrape(port, headers)
            # Ray's OpenCensus export names a gauge's family <name>_1, its OpenTelemetry one <name>
            got = {name: _by_tag(families.get(name) or families.get(name.removesuffix("_1"), []), tag)
                   for name, (tag, _) in want.items()}
            if all(got[name] == pytest.approx(values, rel=1e-9) for name, (_, values) in want.items()):
                break
            assert time.monotonic() < deadline, (got, want)
            time.sleep(1)
        # the dashboard's Actors page lists the run's actors by name
        from ray.util.state import list_actors

        names = {a.name for a in list_actors(address=f"http://{ctx.dashboard_url}", limit=1000)}
        assert {*(f"teacher:{g}" for g in GAMES), "distiller", "evaluator"} <= names, names
        phases = got["ray_byot_phase_seconds_1"]
        assert set(phases) == {"finetune", "ship", "distill", "evaluate", "iteration"}
        assert 0 < phases["finetune"] + phases["distill"] <= phases["iteration"]
    finally:
        ray.shutdown()


def test_the_dashboard_hint_says_where_the_token_is_kept_never_the_token(monkeypatch):
    monkeypatch.delenv("RAY_AUTH_TOKEN", raising=False)
    monkeypatch.delenv("RAY_AUTH_TOKEN_PATH", raising=False)
    assert dashboard_hint(None, auth=True) is None and dashboard_hint("", auth=True) is None
    assert dashboard_hint("127.0.0.1:8265", auth=False) == "Ray dashboard: http://127.0.0.1:8265"
    hint = dashboard_hint("http://10.0.0.1:8265", auth=True)
    assert hint.startswith("Ray dashboard: http://10.0.0.1:8265 ")
    assert "ray get-auth-token" in hint and "~/.ray/auth_token" in hint
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", "/secrets/ray_token")
    assert "/secrets/ray_token" in dashboard_hint("h:1", auth=True)
    monkeypatch.setenv("RAY_AUTH_TOKEN", "s3cr3t-t0ken-value")
    hint = dashboard_hint("h:1", auth=True)
    assert "$RAY_AUTH_TOKEN" in hint and "s3cr3t" not in hint
