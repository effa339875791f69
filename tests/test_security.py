"""Files and settings from someone else: what is data, what is code, what is kept secret,
and what cannot corrupt or hang a run. Real parts only: real modules, real Parquet files,
real MLflow stores, real processes."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import starts_ray

from byot_ray.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parent.parent
SECRET_ADDRESS = "ray://alice:hunter2@head.example:10001/?token=t0k3n&X-Amz-Signature=s1gn"
SECRETS = ("hunter2", "t0k3n", "s1gn")


# --------------------------------------------------------------------------- code-running teachers


@pytest.fixture
def planted_module(tmp_path, monkeypatch):
    """A teacher module that leaves a mark when it is imported: the proof that code ran."""
    mark = tmp_path / "imported"
    (tmp_path / "planted_teacher.py").write_text(
        "from pathlib import Path\n"
        f"Path({str(mark)!r}).write_text('ran')\n"
        "def teacher(game, spec):\n"
        "    import torch\n"
        "    return lambda obs, ids=None: (torch.zeros(obs.shape[0], spec.num_actions), torch.zeros(obs.shape[0]))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield mark
    sys.modules.pop("planted_teacher", None)


@pytest.mark.parametrize("source", ["python:planted_teacher:teacher", "rllib:/some/shared/folder"])
def test_a_config_naming_a_code_running_teacher_is_refused_unless_allowed(source, planted_module):
    with pytest.raises(ConfigError, match=r"^expert_checkpoints\.breakout: .* runs code when loaded .*"
                                          r"teachers\.allow_code=true"):
        load_config(ROOT / "configs/smoke.yaml", ["algo=offline_pd", "games=[breakout]",
                                                  f"expert_checkpoints={{breakout: '{source}'}}"])
    cfg = load_config(ROOT / "configs/smoke.yaml", ["algo=offline_pd", "games=[breakout]", "teachers.allow_code=true",
                                                    f"expert_checkpoints={{breakout: '{source}'}}"])
    assert cfg.teachers.allow_code and not planted_module.exists()  # reading a config runs nothing


def test_load_teacher_runs_no_code_unless_allowed(planted_module):
    from byot_ray.envs import env_spec, settings_for
    from byot_ray.learning.teachers import TeacherError, load_teacher

    cfg = load_config(ROOT / "configs/smoke.yaml")
    spec = env_spec("breakout", settings_for(cfg, "breakout", train=True))
    for source in ("python:planted_teacher:teacher", "rllib:/some/shared/folder"):
        with pytest.raises(TeacherError, match="runs code when loaded"):
            load_teacher(source, "breakout", spec)
    assert not planted_module.exists()
    teacher = load_teacher("python:planted_teacher:teacher", "breakout", spec, allow_code=True)
    assert planted_module.read_text() == "ran" and teacher.num_actions == spec.num_actions


def test_dataset_collect_refuses_a_code_running_expert_before_writing_anything(tmp_path, planted_module, capsys):
    from byot_ray.dataset import main

    out = tmp_path / "ds"
    args = ["collect", "--config", str(ROOT / "configs/smoke.yaml"), "--transitions-per-game", "8",
            "--out", str(out), "--expert", "breakout=python:planted_teacher:teacher", "games=[breakout]"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--expert breakout: 'python:planted_teacher:teacher' runs code when loaded" in err and "--allow-code" in err
    assert not out.exists() and not planted_module.exists()


# --------------------------------------------------------------------------- redaction


@pytest.mark.parametrize("text, redacted", [
    ("https://alice:s3cret@host:5000/path", "https://alice:***@host:5000/path"),  # user and password
    ("https://TOKEN@h/", "https://***@h/"),  # a user part alone is the credential
    ("https://h/?token=abc", "https://h/?token=***"),
    ("postgresql://h/db?password=s3cret", "postgresql://h/db?password=***"),
    ("user:pw@host:6379", "user:***@host:6379"),  # no scheme
    ("https://h/p?a=1&X-Amz-Signature=abc&b=2", "https://h/p?a=1&X-Amz-Signature=***&b=2"),
    ("https://h/?api_key=k1&secret=k2#access_token=k3", "https://h/?api_key=***&secret=***#access_token=***"),
    ("MLflow at https://bob:pw@127.0.0.1:5000 is down", "MLflow at https://bob:***@127.0.0.1:5000 is down"),
    ("https://:tok@h/", "https://:***@h/"),
    # nothing to hide: unchanged
    ("http://host:5000", "http://host:5000"), ("ray://head:10001", "ray://head:10001"), ("auto", "auto"),
    ("sqlite:////data/x@y/mlflow.db", "sqlite:////data/x@y/mlflow.db"), ("s3://bucket/key", "s3://bucket/key"),
])
def test_redact_masks_every_credential_form(text, redacted):
    from byot_ray.redaction import redact

    assert redact(text) == redacted
    assert redact(redacted) == redacted  # idempotent: a redacted value passes through unchanged


def test_public_config_redacts_every_string_and_actors_get_the_service_addresses_redacted():
    from byot_ray.runtime.tracking import actor_config, public_config

    cfg = load_config(ROOT / "configs/smoke.yaml", [f"runtime.ray_address={SECRET_ADDRESS}",
                                                     "mlflow.tracking_uri=https://TOKEN9@mlflow.example/",
                                                     "offline_pd.dataset=s3://k:hunter2@bucket/ds"])
    public = yaml.safe_dump(public_config(cfg))
    assert not any(s in public for s in (*SECRETS, "TOKEN9"))
    sent = actor_config(cfg)
    assert sent.runtime.ray_address == "ray://alice:***@head.example:10001/?token=***&X-Amz-Signature=***"
    assert sent.mlflow.tracking_uri == "https://***@mlflow.example/"
    assert sent.offline_pd.dataset == cfg.offline_pd.dataset  # what actors read stays as given
    assert cfg.runtime.ray_address == SECRET_ADDRESS  # the driver itself still connects with it


# --------------------------------------------------------------------------- a run with secrets and a restore

# A run on a Ray this process started (so runtime.ray_address, with its credentials, is
# only configuration), whose distiller is killed during iteration 4 while the last
# checkpoint is iteration 2's (checkpoint.every_iterations=2): iteration 3, already
# logged, runs again after the restore. What the restarted-to-be distiller was given as
# ray_address is printed first: what actors receive.
def _run_with_secrets_and_a_lost_distiller() -> str:
    from conftest import kill_the_distiller_once

    return kill_the_distiller_once("self.run.state.iteration >= 3", before="""
        address = ray.get(self.central.__ray_call__.remote(lambda actor: actor.cfg.runtime.ray_address))
        print("[test] the distiller's ray_address: " + address, flush=True)
    """) + """
import json
from byot_ray.algorithms.loop import train
from byot_ray.config import load_config

ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")
out = train(load_config("configs/smoke.yaml", sys.argv[1:]), "configs/smoke.yaml", progress=False)
print("[test] returned " + json.dumps({k: v for k, v in out.items() if k not in ("rows", "aggregates")}), flush=True)
"""


@pytest.fixture(scope="module")
@starts_ray
def restored_run(tmp_path_factory):
    """The run above, once for the tests that read it: (process, store URI, run folder, returned)."""
    import subprocess

    from conftest import sqlite_store

    tmp = tmp_path_factory.mktemp("restored")
    store = sqlite_store(tmp / "mlflow.db")
    r = subprocess.run([sys.executable, "-c", _run_with_secrets_and_a_lost_distiller(),
                        f"output_dir={tmp / 'runs'}", f"mlflow.tracking_uri={store}", "runtime.num_cpus=2",
                        "env_steps_per_game=1024", "checkpoint.every_iterations=2", "eval.every_iterations=5",
                        "games=[breakout, asterix]", "mlflow.report=false", f"runtime.ray_address={SECRET_ADDRESS}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=500)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    returned = json.loads(r.stdout.split("[test] returned ", 1)[1].splitlines()[0])
    return r, store, Path(returned["run_dir"]), returned


def _run(store):
    import mlflow

    client = mlflow.tracking.MlflowClient(tracking_uri=store)
    return client, client.search_runs([client.get_experiment_by_name("byot_ray_smoke").experiment_id])[0]


def test_no_step_is_logged_twice_after_an_in_process_restore(restored_run):
    """checkpoint.every_iterations=2 and a distiller lost in iteration 4: the restore goes
    back to iteration 2, iterations 3 and 4 run again, and every (key, step) is in MLflow once."""
    r, store, _, _ = restored_run
    assert "[test] the distiller was killed and restarted" in r.stdout
    assert "restored the central actor at iteration 2" in r.stdout, r.stdout[-3000:]
    client, run = _run(store)
    assert run.info.status == "FINISHED" and run.data.metrics["fault/distiller_restores"] == 1
    for key in ("perf/iteration_s", "distill/kl/breakout", "train/return/asterix", "fault/distiller_restores"):
        steps = [m.step for m in client.get_metric_history(run.info.run_id, key)]
        assert sorted(steps) == [256, 512, 768, 1024], (key, steps)


def test_done_is_written_after_the_mlflow_run_ended(restored_run):
    """A run that stopped between the two is resumed (no DONE) and ends its MLflow run."""
    from datetime import datetime

    _, store, run_dir, _ = restored_run
    _, run = _run(store)
    done = datetime.fromisoformat((run_dir / "DONE").read_text())
    assert run.info.status == "FINISHED" and done.timestamp() * 1000 >= run.info.end_time


def test_credentials_stay_out_of_params_run_folder_messages_actors_and_returned_values(restored_run):
    r, store, run_dir, returned = restored_run
    client, run = _run(store)
    assert run.data.params["runtime.ray_address"] == "ray://alice:***@head.example:10001/?token=***&X-Amz-Signature=***"
    logged = " ".join([*run.data.params.values(), *run.data.tags.values()])
    saved = (run_dir / "config.yaml").read_text()
    assert yaml.safe_load(saved)["runtime"]["ray_address"] == run.data.params["runtime.ray_address"]
    assert "[test] the distiller's ray_address: ray://alice:***@head.example" in r.stdout  # what actors received
    for secret in SECRETS:
        assert secret not in logged and secret not in saved
        assert secret not in r.stdout and secret not in r.stderr
        assert secret not in json.dumps(returned)


# --------------------------------------------------------------------------- one run per folder

# Holds the lock of the run folder argv[1] ("wait": waits for it) until a line on stdin.
_HOLD = """
import sys
from pathlib import Path
from byot_ray.runtime.runlock import RunLock
lock = RunLock(Path(sys.argv[1]), wait=sys.argv[2:] == ["wait"], say=lambda s: print(s, flush=True), poll_s=0.1)
print("locked", flush=True)
sys.stdin.readline()
lock.release()
"""


def _holder(root, *args):
    import subprocess

    return subprocess.Popen([sys.executable, "-c", _HOLD, str(root), *args], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)


def _lines_until(proc, want: str, timeout_s: float = 60) -> list[str]:
    """``proc``'s stdout lines up to the one that is ``want`` (or fail within the deadline)."""
    import select
    import time

    lines, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if select.select([proc.stdout], [], [], 0.5)[0]:
            line = proc.stdout.readline().rstrip("\n")
            lines.append(line)
            if line == want:
                return lines
            if not line and proc.poll() is not None:
                break
    raise AssertionError(f"no {want!r} from process {proc.pid} within {timeout_s} s: {lines}")


@pytest.mark.subprocess
def test_a_second_identical_command_fails_at_once_naming_the_running_one(tmp_path):
    """A real process holds the run folder; the same command in another process is refused
    before Ray starts, naming the holder's PID and host."""
    import socket
    import subprocess
    import time

    root = tmp_path / "runs" / "smoke-byot-seed0"  # the run name of configs/smoke.yaml
    root.mkdir(parents=True)
    first = _holder(root)
    try:
        _lines_until(first, "locked")
        t = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "byot_ray.main", "--config", "configs/smoke.yaml", "--no-progress",
                            f"output_dir={tmp_path / 'runs'}", f"mlflow.tracking_uri=sqlite:///{tmp_path / 'm.db'}"],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
        took = time.monotonic() - t
    finally:
        first.communicate("\n", timeout=30)
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert f"RunLocked: run folder {root} is in use by a run still going (PID {first.pid} on host " \
           f"{socket.gethostname()}" in r.stderr and "--wait" in r.stderr, r.stderr[-2000:]
    assert "plan:" not in r.stdout and not (tmp_path / "m.db").exists()  # before Ray and MLflow
    assert not (root / "CURRENT").exists()  # and the holder's folder untouched
    assert took < 60  # at once: not after a placement or connect timeout


@pytest.mark.subprocess
def test_the_command_with_wait_waits_for_the_running_one(tmp_path):
    """``python -m byot_ray.main --wait``: the same command waits, saying for whom, instead of
    failing (stopped here before the holder ends, so no Ray is started)."""
    import signal
    import subprocess

    root = tmp_path / "runs" / "smoke-byot-seed0"
    root.mkdir(parents=True)
    first = _holder(root)
    try:
        _lines_until(first, "locked")
        second = subprocess.Popen([sys.executable, "-m", "byot_ray.main", "--config", "configs/smoke.yaml", "--wait",
                                   "--no-progress", f"output_dir={tmp_path / 'runs'}",
                                   f"mlflow.tracking_uri=sqlite:///{tmp_path / 'm.db'}"],
                                  cwd=ROOT, stdout=subprocess.PIPE, text=True, start_new_session=True)
        try:
            waiting = f"[byot_ray] waiting for the run folder {root}, in use by PID {first.pid} on host "
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                line = second.stdout.readline()
                if line.startswith(waiting) or not line:
                    break
            assert line.startswith(waiting) and second.poll() is None, line
        finally:
            os.killpg(second.pid, signal.SIGKILL)
            second.wait(timeout=30)
    finally:
        first.communicate("\n", timeout=30)


@pytest.mark.subprocess
def test_wait_waits_for_the_holder_and_a_killed_holders_lock_is_taken_over(tmp_path):
    import signal
    import socket

    root = tmp_path / "run"
    root.mkdir()
    first = _holder(root)
    _lines_until(first, "locked")
    held = json.loads((root / ".lock").read_text())
    assert held["pid"] == first.pid and held["host"] == socket.gethostname()
    waiter = _holder(root, "wait")
    try:
        _lines_until(waiter, f"waiting for the run folder {root}, in use by PID {first.pid} on host {held['host']}, "
                             f"started {held['started']}: {held['command']} (--wait)")
        first.communicate("\n", timeout=30)  # the holder ends cleanly: the waiter goes on, no takeover
        assert _lines_until(waiter, "locked") == ["locked"]
        waiter.send_signal(signal.SIGKILL)  # killed while holding it
        waiter.wait(timeout=30)
        taker = _holder(root)
        lines = _lines_until(taker, "locked")
        assert lines[0].startswith(f"taking over the lock of {root}: its last holder (PID {waiter.pid} on host ")
        assert lines[0].endswith("ended without releasing it (it was killed)")
        taker.communicate("\n", timeout=30)
    finally:
        for p in (first, waiter):
            if p.poll() is None:
                p.kill()


@pytest.mark.parametrize("pointer", ["../../elsewhere", "/etc", "20250101-120000-000000/../..", "", "\x00\x01"])
def test_a_current_pointer_outside_the_run_folder_is_refused_naming_the_file(tmp_path, pointer):
    from byot_ray.runtime.run_folder import open_run_dir

    cfg = load_config(ROOT / "configs/smoke.yaml", [f"output_dir={tmp_path / 'runs'}"])
    root = tmp_path / "runs" / "x"
    root.mkdir(parents=True)
    (root / "CURRENT").write_text(pointer)
    with pytest.raises(ConfigError, match=rf"^{root / 'CURRENT'}: names .* not a run folder of {root}"):
        open_run_dir(cfg, "x")
    run_dir, resuming, lock = open_run_dir(load_config(overrides=[f"output_dir={tmp_path / 'runs'}",
                                                                    "checkpoint.resume=false"]), "x")
    lock.release()  # a new run (resume=false) does not follow the pointer: it replaces it
    assert not resuming and run_dir.parent == root and (root / "CURRENT").read_text() == run_dir.name


# --------------------------------------------------------------------------- writes that cannot tear


def test_small_files_are_written_whole_or_not_at_all(tmp_path, monkeypatch):
    """A write that fails midway (here: the disk is full at fsync) leaves the previous file
    as it was and no temp file beside it."""
    import os

    from byot_ray.files import write_atomic
    from byot_ray.reporting.scoring import write_csv

    path = tmp_path / "results.csv"
    write_csv(path, [{"game": "breakout", "score": 1.0}])
    before = path.read_bytes()

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    for write in (lambda: write_csv(path, [{"game": "breakout", "score": 2.0}]), lambda: write_atomic(path, "x")):
        with pytest.raises(OSError, match="No space left"):
            write()
        assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv"]


def test_a_damaged_config_yaml_is_a_named_error_on_resume(tmp_path):
    from byot_ray.runtime.run_folder import check_resumed_config
    from byot_ray.runtime.tracking import public_config

    (tmp_path / "config.yaml").write_text("algo: byot\nppo: {clip: 0.1\n")  # torn mid-write
    with pytest.raises(ConfigError, match=rf"^resume: {tmp_path / 'config.yaml'} is damaged"):
        check_resumed_config(tmp_path, public_config(load_config()), force=False)


def test_a_resume_that_changes_the_config_tags_the_mlflow_run(tmp_path):
    """MLflow params are written once: a resume with a changed key (allowed, or forced) says
    so in ``resume/<key>`` tags of the same run (a real SQLite store)."""
    import mlflow

    from byot_ray.runtime.run_folder import check_resumed_config
    from byot_ray.runtime.tracking import Tracker, public_config
    from conftest import sqlite_store

    store = sqlite_store(tmp_path / "mlflow.db")
    started = load_config(ROOT / "configs/smoke.yaml", [f"mlflow.tracking_uri={store}"])
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(public_config(started), sort_keys=False))
    first = Tracker(started)
    first.finish(status="FAILED")
    now = load_config(ROOT / "configs/smoke.yaml", [f"mlflow.tracking_uri={store}", "env_steps_per_game=4096",
                                                    "ppo.clip=0.3", "checkpoint.resume=force"])
    changes = check_resumed_config(tmp_path, public_config(now), force=True)
    clip = started.ppo.clip  # smoke's (minatar5's) own value
    assert changes == {"checkpoint.resume": (True, "force"), "env_steps_per_game": (512, 4096),
                       "ppo.clip": (clip, 0.3)}
    again = Tracker(now, run_id=first.run_id)
    again.tag_resume(changes, iteration=2)
    again.finish()
    run = mlflow.tracking.MlflowClient(store).get_run(first.run_id)
    assert run.data.tags["resume/ppo.clip"] == f"{clip} -> 0.3 (resumed at iteration 2)"
    assert run.data.tags["resume/env_steps_per_game"] == "512 -> 4096 (resumed at iteration 2)"
    assert run.data.params["ppo.clip"] == str(clip)  # the params keep what the run started with


# --------------------------------------------------------------------------- datasets from someone else


def uniform_teacher(game, spec):
    """A data teacher for the datasets below (named by python:test_security:uniform_teacher)."""
    import torch

    return lambda obs, ids=None: (torch.zeros(obs.shape[0], spec.num_actions), torch.zeros(obs.shape[0]))


DATASET_GAMES = ["breakout", "freeway"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A real dataset of two games, two part files each (collected once per module)."""
    from byot_ray.dataset import collect

    cfg = load_config(ROOT / "configs/smoke.yaml", [f"games={DATASET_GAMES}".replace("'", ""), "teachers.allow_code=true",
                                                    "eval.episodes=1", "envs.eval_num_envs=1"])
    root = tmp_path_factory.mktemp("dataset") / "ds"
    collect(cfg, DATASET_GAMES, {g: "python:test_security:uniform_teacher" for g in DATASET_GAMES}, root,
            2 * cfg.ppo.horizon * cfg.envs.num_envs, say=lambda s: None)
    return root


def _manifest(root, game="breakout"):
    return root / f"game={game}" / "_manifest.json"


def _edit_manifest(root, change, game="breakout"):
    m = json.loads(_manifest(root, game).read_text())
    change(m)
    _manifest(root, game).write_text(json.dumps(m))


def _rewrite_part(root, table_change, part="part-00000.parquet", game="breakout", same_manifest_sha=False):
    """Replace a part file by ``table_change(table)``, with the manifest's sha256 made to
    match (someone edited both) unless ``same_manifest_sha``."""
    import hashlib

    import pyarrow.parquet as pq

    path = root / f"game={game}" / part
    pq.write_table(table_change(pq.read_table(path)), path)
    if not same_manifest_sha:
        sha = hashlib.sha256(path.read_bytes()).hexdigest()
        _edit_manifest(root, lambda m: [f.update(sha256=sha) for f in m["files"] if f["name"] == part], game)


def _truncate(root):
    path = root / "game=breakout" / "part-00001.parquet"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _outside_link(root):
    """A part file that is a link to a copy elsewhere: the checksum matches, the place does not."""
    import shutil

    part = root / "game=breakout" / "part-00000.parquet"
    elsewhere = root.parent / "elsewhere.parquet"
    shutil.move(part, elsewhere)
    part.symlink_to(elsewhere)


DAMAGE = {
    "truncated file": (_truncate, r"part-00001\.parquet: changed since it was written \(truncated or not Parquet"),
    "fewer rows than the manifest says": (
        lambda r: _rewrite_part(r, lambda t: t.slice(0, 3)), r"part-00000\.parquet: holds 3 rows, its _manifest\.json says 8"),
    "edited manifest rows": (
        lambda r: _edit_manifest(r, lambda m: (m["files"][0].update(rows=9, transitions=9 * 16),
                                               m.update(transitions=m["transitions"] + 16))),
        r"part-00000\.parquet: holds 8 rows, its _manifest\.json says 9"),
    "rows and transitions disagree": (
        lambda r: _edit_manifest(r, lambda m: m["files"][0].update(rows=9)),
        r"_manifest\.json: files\[0\] \(part-00000\.parquet\): rows 9 and transitions 128"),
    "zero rows": (lambda r: _edit_manifest(r, lambda m: m["files"][0].update(rows=0, transitions=0)),
                  r"files\[0\] \(part-00000\.parquet\): rows 0"),
    "wrong schema": (lambda r: _rewrite_part(r, lambda t: t.drop_columns(["value"])),
                     r"part-00000\.parquet: its columns or layout"),
    "another game's layout": (
        lambda r: _rewrite_part(r, lambda t: t.replace_schema_metadata({b"byot_batch": json.dumps(
            {**json.loads(t.schema.metadata[b"byot_batch"]), "num_actions": 3}).encode()})),
        r"part-00000\.parquet: its columns or layout"),
    "not Parquet (checksum edited to match)": (
        lambda r: (_rewrite_part(r, lambda t: t),
                   (r / "game=breakout" / "part-00000.parquet").write_bytes(b"PAR1 not really"),
                   _edit_manifest(r, lambda m: m["files"][0].update(
                       sha256=__import__("hashlib").sha256(b"PAR1 not really").hexdigest()))),
        r"part-00000\.parquet: not a dataset file"),
    "absolute file name": (lambda r: _edit_manifest(r, lambda m: m["files"][0].update(name="/etc/passwd")),
                           r"files\[0\]: name '/etc/passwd' is not a part file of this folder"),
    "file name out of the folder": (
        lambda r: _edit_manifest(r, lambda m: m["files"][0].update(name="../game=freeway/part-00000.parquet")),
        r"files\[0\]: name '\.\./game=freeway/part-00000\.parquet' is not a part file"),
    "foreign file name": (lambda r: _edit_manifest(r, lambda m: m["files"][0].update(name="evil.parquet")),
                          r"name 'evil\.parquet' is not a part file"),
    "the same file twice": (
        lambda r: _edit_manifest(r, lambda m: m["files"][1].update(name=m["files"][0]["name"])),
        r"files\[1\]: name 'part-00000\.parquet' is not a part file of this folder \(part-NNNNN\.parquet, each once\)"),
    "a link out of the folder": (_outside_link, r"part-00000\.parquet: a link to .*elsewhere\.parquet, not a file of"),
    "missing file": (lambda r: (r / "game=breakout" / "part-00001.parquet").unlink(),
                     r"part-00001\.parquet: missing \(listed in _manifest\.json\)"),
    "empty game": (lambda r: _edit_manifest(r, lambda m: m.update(files=[], transitions=0)),
                   r"game=breakout/_manifest\.json: lists no files \(an empty game\)"),
    "malformed manifest": (lambda r: _manifest(r).write_text('{"files": [{"name": "part-0'),
                           r"game=breakout/_manifest\.json cannot be read \(JSONDecodeError"),
    "manifest of another kind": (lambda r: _manifest(r).write_text("[1, 2, 3]"),
                                 r"game=breakout/_manifest\.json: not a manifest"),
    "manifest total edited": (lambda r: _edit_manifest(r, lambda m: m.update(transitions=1)),
                              r"_manifest\.json: transitions 1 is not the sum over its files \(256\)"),
    "no expert score": (lambda r: _edit_manifest(r, lambda m: m.pop("expert_eval")), r"expert_eval\.score None"),
    "malformed dataset.json": (lambda r: (r / "dataset.json").write_text("{"), r"dataset\.json cannot be read"),
    "dataset.json without games": (
        lambda r: (r / "dataset.json").write_text(json.dumps({**json.loads((r / "dataset.json").read_text()),
                                                              "games": {}})),
        r"dataset\.json: games: expected a mapping of at least one game"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_a_damaged_dataset_is_refused_by_name_before_ray_starts_within_seconds(dataset, tmp_path, case):
    """Each damage, on a copy of a real dataset, through the run's own check (offline_pd's
    ``load_inputs``, before Ray): a ConfigError naming the file within seconds."""
    import shutil
    import time

    from byot_ray import algorithms

    root = tmp_path / "ds"
    shutil.copytree(dataset, root, symlinks=True)
    damage, message = DAMAGE[case]
    damage(root)
    t = time.monotonic()
    with pytest.raises(ConfigError, match=r"^offline_pd\.dataset: .*" + message):
        cfg = load_config(ROOT / "configs/smoke.yaml", ["algo=offline_pd", f"offline_pd.dataset={root}",
                                                        "games=[breakout, freeway]"])
        algorithms.get("offline_pd").load_inputs(cfg, DATASET_GAMES)
    assert time.monotonic() - t < 10


def test_the_undamaged_dataset_passes_the_same_check(dataset):
    from byot_ray import algorithms

    cfg = load_config(ROOT / "configs/smoke.yaml", ["algo=offline_pd", f"offline_pd.dataset={dataset}",
                                                    "games=[breakout, freeway]"])
    algorithms.get("offline_pd").load_inputs(cfg, DATASET_GAMES)


def test_a_file_shortened_after_verification_ends_the_stream_with_a_named_error(dataset, tmp_path, one_ray):
    """A part file that loses rows after the run verified it (the reader's manifest says 8):
    ``take`` used to wait forever for the rows missing (a 0-row slice, again and again)."""
    import shutil
    import signal

    import pyarrow.parquet as pq

    from byot_ray.dataset import DatasetError, DatasetStream, ExpertDataset

    root = tmp_path / "ds"
    shutil.copytree(dataset, root)
    ds = ExpertDataset(root)
    ds.verify("breakout")
    part = root / "game=breakout" / "part-00000.parquet"
    pq.write_table(pq.read_table(part).slice(0, 3), part)
    stream = DatasetStream(ds, "breakout", seed=0, rows_per_read=8)  # one file a read

    def hung(*_):
        raise AssertionError("take() did not return within 120 s")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(120)
    try:
        with pytest.raises(DatasetError, match=r"^game 'breakout': read \d \(part-00000\.parquet\) gave 3 rows, "
                                               r"its _manifest\.json says 8: the dataset changed after it was verified"):
            for position in range(0, 32, 8):
                stream.take(position, 8)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_a_hung_phase_stops_the_run_naming_the_actor_it_waited_for(tmp_path, one_ray):
    """``RunPlacement.gather`` on a whole placement group: calls that answer are returned;
    one that never does ends in ``PhaseTimeout`` after ``runtime.phase_timeout_s``, naming its game."""
    import time

    import ray
    from ray.util.placement_group import placement_group
    from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

    from byot_ray.learning.checkpoint import RunState
    from byot_ray.runtime.placement import RunPlacement
    from byot_ray.runtime.planner import PhaseTimeout

    @ray.remote(num_cpus=0)
    class Phase:
        def run(self, seconds: float) -> dict:
            time.sleep(seconds)
            return {"slept": seconds}

    pg = placement_group([{"CPU": 1}])
    ray.get(pg.ready(), timeout=60)
    actors = [Phase.options(scheduling_strategy=PlacementGroupSchedulingStrategy(pg)).remote() for _ in range(2)]
    session = RunPlacement(load_config(overrides=["runtime.phase_timeout_s=3"]), ["breakout", "freeway"],
                           RunState(iteration=4), tmp_path, say=print)
    session.pg = pg
    assert session.gather([a.run.remote(0.5) for a in actors]) == [{"slept": 0.5}] * 2
    t = time.monotonic()
    with pytest.raises(PhaseTimeout, match=r"^the per-game actors of freeway did not answer within "
                                           r"runtime\.phase_timeout_s=3 s while the placement group was whole .* "
                                           r"stopped at iteration 4"):
        session.gather([actors[0].run.remote(0), actors[1].run.remote(3600)])
    assert 3 <= time.monotonic() - t < 30


# --------------------------------------------------------------------------- dependency floors

# each floor, the release just below it that the known hole is in, and the hole
FLOORS = {"torch": ("2.6", "2.5.1", "CVE-2025-32434"), "pyarrow": ("14.0.1", "14.0.0", "CVE-2023-47248"),
          "mlflow": ("3.10", "3.9.0", "CVE-2026-2614"), "ray": ("2.61", "2.60.0", "CVE-2025-62593")}


def test_dependency_floors_exclude_the_known_holes_and_setup_agrees():
    import importlib.metadata
    import re
    import tomllib

    from packaging.requirements import Requirement

    deps = {r.name: r for r in map(Requirement, tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"])}
    docs = (ROOT / "docs/security.md").read_text()
    for name, (floor, vulnerable, cve) in FLOORS.items():
        spec = deps[name].specifier
        assert floor in spec and vulnerable not in spec, (name, str(spec))
        assert importlib.metadata.version(name) in spec, f"the installed {name} is below its floor"
        assert cve in docs and f"`{name}" in docs  # the security page says what each floor excludes
    assert "4.0.0" not in deps["mlflow"].specifier  # the code targets MLflow 3's UI
    setup = (ROOT / "scripts/setup.sh").read_text()
    (torch,) = re.findall(r'TORCH="([^"]+)"', setup)
    assert Requirement(torch) == deps["torch"]  # the floor's spec
    assert not re.search(r"torch[<>=]=?\d", setup.replace(f'TORCH="{torch}"', ""))  # and no other


@pytest.mark.parametrize("host, dashboard, auth, said", [
    ("127.0.0.1", True, False, None), ("localhost", True, False, None), ("::1", True, False, None),
    ("0.0.0.0", True, True, "listen there, reachable from the network; token authentication is on"),
    ("0.0.0.0", True, False, "token authentication is OFF"),
    ("10.1.2.3", False, True, "with runtime.include_dashboard=true the Ray dashboard"),
    ("head.example", True, True, "runtime.dashboard_host='head.example' is not a loopback address"),
])
def test_a_local_ray_warns_when_its_dashboard_host_is_not_loopback(host, dashboard, auth, said):
    from byot_ray.runtime.connect import dashboard_warning

    warning = dashboard_warning(host, dashboard, auth)
    assert warning is None if said is None else said in warning
