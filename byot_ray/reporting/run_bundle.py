"""A finished MLflow run as one JSON document, and back into a store.

A long benchmark trains its units on several machines, each with its own MLflow store, and
a report reads its runs from one store. So each finished run travels as a bundle beside
the benchmark's committed snapshot: its name, status and times, params, tags, every metric's
whole history (step, value, timestamp) and its small text artifacts (``evaluation.json``,
``config.yaml``, ``results.csv``; checkpoints and figures stay behind). ``import_run`` writes
it into another store as a new run tagged with the original's id, once.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from byot_ray.files import sqlite_artifact_location

BUNDLE_VERSION = 1
#: The artifacts a report reads (``evaluation.json``) and what says how the run was made.
TEXT_ARTIFACTS = ("evaluation.json", "config.yaml", "results.csv")
#: The tag an imported run carries: the run id it was exported from (imports are idempotent).
IMPORTED_FROM = "byot_ray.imported_from"
_INTERNAL_TAGS = ("mlflow.runName",)  # set by create_run itself


def _client(tracking_uri: str):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=tracking_uri)


def export_run(tracking_uri: str, run_id: str, artifacts: tuple[str, ...] = TEXT_ARTIFACTS) -> dict:
    """The bundle of run ``run_id`` of the store at ``tracking_uri``."""
    client = _client(tracking_uri)
    run = client.get_run(run_id)
    present = {a.path for a in client.list_artifacts(run_id) if not a.is_dir}
    texts = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in artifacts:
            if name in present:
                texts[name] = Path(client.download_artifacts(run_id, name, tmp)).read_text()
    return {
        "version": BUNDLE_VERSION, "run_id": run_id, "run_name": run.info.run_name,
        "experiment": client.get_experiment(run.info.experiment_id).name,
        "status": run.info.status, "start_time": run.info.start_time, "end_time": run.info.end_time,
        "params": dict(run.data.params),
        "tags": {k: v for k, v in run.data.tags.items() if k not in _INTERNAL_TAGS},
        "metrics": {k: [[m.step, m.value, m.timestamp] for m in
                        sorted(client.get_metric_history(run_id, k), key=lambda m: (m.step, m.timestamp))]
                    for k in sorted(run.data.metrics)},
        "artifacts": texts,
    }


def has_run(tracking_uri: str, run_id: str) -> bool:
    """Whether the store at ``tracking_uri`` holds run ``run_id``."""
    try:
        _client(tracking_uri).get_run(run_id)
    except Exception:  # noqa: BLE001 - MLflow raises its own error for an unknown run
        return False
    return True


def imported_run_id(tracking_uri: str, bundle: dict) -> str | None:
    """The id of ``bundle``'s run in this store, if it was imported (or made) here."""
    client = _client(tracking_uri)
    exp = client.get_experiment_by_name(bundle["experiment"])
    if exp is None:
        return None
    if has_run(tracking_uri, bundle["run_id"]):  # this very store made it
        return bundle["run_id"]
    hits = client.search_runs([exp.experiment_id], f"tags.`{IMPORTED_FROM}` = '{bundle['run_id']}'", max_results=1)
    return hits[0].info.run_id if hits else None


def import_run(tracking_uri: str, bundle: dict) -> str:
    """Write ``bundle`` into the store at ``tracking_uri`` (its experiment made if missing) and
    return the run's id there; a run already imported, or made by this store, is not written
    again."""
    from mlflow.entities import Metric, Param

    if bundle.get("version") != BUNDLE_VERSION:
        raise ValueError(f"run bundle version {bundle.get('version')!r}: this reads version {BUNDLE_VERSION}")
    done = imported_run_id(tracking_uri, bundle)
    if done is not None:
        return done
    client = _client(tracking_uri)
    exp = client.get_experiment_by_name(bundle["experiment"])
    exp_id = exp.experiment_id if exp is not None else client.create_experiment(
        bundle["experiment"], artifact_location=sqlite_artifact_location(tracking_uri))
    run = client.create_run(exp_id, start_time=bundle["start_time"], run_name=bundle["run_name"],
                            tags={**bundle["tags"], IMPORTED_FROM: bundle["run_id"]})
    rid = run.info.run_id
    params = [Param(k, str(v)) for k, v in bundle["params"].items()]
    for i in range(0, len(params), 100):
        client.log_batch(rid, params=params[i:i + 100])
    points = [Metric(k, v, ts, step) for k, pts in bundle["metrics"].items() for step, v, ts in pts]
    for i in range(0, len(points), 1000):
        client.log_batch(rid, metrics=points[i:i + 1000])
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in bundle["artifacts"].items():
            path = Path(tmp) / name
            path.write_text(text)
            client.log_artifact(rid, str(path))
    client.set_terminated(rid, status=bundle["status"], end_time=bundle["end_time"])
    return rid


def read_bundles(path: Path) -> dict[str, dict]:
    """``{key: bundle}`` of a bundle file; empty where it does not exist."""
    path = Path(path)
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    if data.get("version") != BUNDLE_VERSION:
        raise ValueError(f"{path}: run bundle file version {data.get('version')!r}, this reads {BUNDLE_VERSION}")
    return data["runs"]


def write_bundles(path: Path, runs: dict[str, dict]) -> None:
    """Write ``{key: bundle}`` atomically, one run per line (a new run is a one-line diff)."""
    from byot_ray.files import write_atomic

    lines = [f"{json.dumps(k)}: {json.dumps(runs[k], sort_keys=True)}" for k in sorted(runs)]
    write_atomic(Path(path), '{"version": %d, "runs": {\n' % BUNDLE_VERSION + ",\n".join(lines) + "\n}}\n")
