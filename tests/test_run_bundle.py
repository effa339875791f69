"""A run carried between MLflow stores as a bundle: known answer, a made-up run exported from
one real store and imported into another is the same run (params, tags, every metric's
history, its text artifacts, its status), once."""

from __future__ import annotations

import json

import pytest

from byot_ray.reporting import run_bundle


def _store(tmp_path, name):
    return f"sqlite:///{tmp_path / name}.db"


def test_a_run_exported_and_imported_is_the_same_run(tmp_path):
    from mlflow.tracking import MlflowClient

    src, dst = _store(tmp_path, "a"), _store(tmp_path, "b")
    client = MlflowClient(tracking_uri=src)
    exp = client.create_experiment("bench", artifact_location=str(tmp_path / "art_a"))
    run = client.create_run(exp, run_name="byot-seed100-abc/1", tags={"algo": "byot", "games": "breakout seaquest"})
    rid = run.info.run_id
    client.log_param(rid, "distill.steps", "1000")
    for step, v in ((81920, 1.5), (163840, 2.25), (163840, 2.5)):  # a step logged twice keeps both points
        client.log_metric(rid, "eval/score/breakout", v, step=step, timestamp=1000 + step // 81920)
    client.log_metric(rid, "final/score/breakout", 9.0, step=983040, timestamp=5)
    (tmp_path / "evaluation.json").write_text(json.dumps({"breakout": [1, 2, 3]}))
    (tmp_path / "latest.pt").write_bytes(b"\0" * 10)  # not carried
    client.log_artifact(rid, str(tmp_path / "evaluation.json"))
    client.log_artifact(rid, str(tmp_path / "latest.pt"))
    client.set_terminated(rid, status="FINISHED", end_time=run.info.start_time + 7)

    b = run_bundle.export_run(src, rid)
    assert b["metrics"]["eval/score/breakout"] == [[81920, 1.5, 1001], [163840, 2.25, 1002], [163840, 2.5, 1002]]
    assert set(b["artifacts"]) == {"evaluation.json"} and b["status"] == "FINISHED"
    assert b["tags"] == {"algo": "byot", "games": "breakout seaquest", **{k: v for k, v in b["tags"].items()
                                                                         if k.startswith("mlflow.")}}

    new = run_bundle.import_run(dst, b)
    assert new != rid and run_bundle.import_run(dst, b) == new  # once
    assert run_bundle.import_run(src, b) == rid  # the store that made it already has it
    again = run_bundle.export_run(dst, new)
    assert again["tags"].pop(run_bundle.IMPORTED_FROM) == rid
    for k in ("run_name", "experiment", "status", "start_time", "end_time", "params", "tags", "metrics", "artifacts"):
        assert again[k] == b[k], k
    other = MlflowClient(tracking_uri=dst)
    made = other.get_experiment_by_name("bench")
    assert len(other.search_runs([made.experiment_id])) == 1
    assert made.artifact_location == (tmp_path / "artifacts").as_uri()  # beside the store, not ./mlruns

    path = tmp_path / "runs.json"
    run_bundle.write_bundles(path, {"byot/seed100@abc": b})
    assert run_bundle.read_bundles(path) == {"byot/seed100@abc": b}
    assert len(path.read_text().splitlines()) == 3  # one line per run
    assert run_bundle.read_bundles(tmp_path / "none.json") == {}
    with pytest.raises(ValueError, match="version"):
        run_bundle.import_run(dst, {**b, "version": 99})
