"""Checkpoints: atomic, weights_only-loadable, corrupt files refused by name."""

import random

import numpy as np
import pytest
import torch

from byot_ray.learning import checkpoint
from byot_ray.learning.checkpoint import (CheckpointError, find_latest, load_checkpoint, load_latest, rng_state,
                                          save_checkpoint, set_rng_state)


def _state(i=1):
    return {"student": {"w": torch.full((3,), float(i))}, "optimizer": {"state": {}, "param_groups": []},
            "iteration": i, "env_steps_per_game": 100 * i, "rng": rng_state(), "mlflow_run_id": "abc"}


def test_round_trip_with_weights_only(tmp_path):
    path = save_checkpoint(tmp_path, _state(3))
    raw = torch.load(path, weights_only=True)  # no pickled objects inside
    assert raw["iteration"] == 3
    loaded = load_checkpoint(path)
    assert torch.equal(loaded["student"]["w"], torch.full((3,), 3.0)) and loaded["mlflow_run_id"] == "abc"


def test_a_new_checkpoint_keeps_the_previous_one(tmp_path):
    save_checkpoint(tmp_path, _state(1))
    save_checkpoint(tmp_path, _state(2))
    assert load_checkpoint(tmp_path / "latest.pt")["iteration"] == 2
    assert load_checkpoint(tmp_path / "previous.pt")["iteration"] == 1
    assert not list(tmp_path.glob(".ckpt-*"))  # no temporary file left behind


def test_corrupt_or_incomplete_checkpoints_are_refused_by_name(tmp_path):
    save_checkpoint(tmp_path, _state(1))
    save_checkpoint(tmp_path, _state(2))
    latest = tmp_path / "latest.pt"
    latest.write_bytes(latest.read_bytes()[:100])  # truncated mid-file
    with pytest.raises(CheckpointError, match=r"latest\.pt.*cannot be read.*previous\.pt"):
        load_checkpoint(latest)
    assert load_checkpoint(tmp_path / "previous.pt")["iteration"] == 1  # nothing lost
    torch.save({"format": 1, "iteration": 1}, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match="missing env_steps_per_game, student"):
        load_checkpoint(tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    assert find_latest(tmp_path) == latest


def test_a_checkpoint_of_another_format_version_is_refused_naming_it(tmp_path):
    save_checkpoint(tmp_path, _state(1))
    state = torch.load(tmp_path / "latest.pt", weights_only=True)
    torch.save(dict(state, format=2), tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match=r"future\.pt.* format version 2; this byot_ray reads format version 1"):
        load_checkpoint(tmp_path / "future.pt")


def test_a_failed_write_leaves_the_old_checkpoint(tmp_path, monkeypatch):
    save_checkpoint(tmp_path, _state(1))

    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError):
        save_checkpoint(tmp_path, _state(2))
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "latest.pt")["iteration"] == 1
    assert not list(tmp_path.glob(".ckpt-*"))


def test_rng_state_round_trip():
    state = rng_state()
    a = (random.random(), np.random.rand(), torch.rand(1).item())
    set_rng_state(state)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == a


def test_a_crash_during_rotation_leaves_a_latest_checkpoint(tmp_path, monkeypatch):
    """Killed between keeping previous.pt and renaming the new file: latest.pt is still the
    old checkpoint (the rotation used to rename it away first, leaving none)."""
    save_checkpoint(tmp_path, _state(1))
    save_checkpoint(tmp_path, _state(2))

    class Killed(BaseException):
        pass

    def crash(stage):
        if stage == "rotated":
            raise Killed
    monkeypatch.setattr(checkpoint, "FAULT_HOOK", crash)
    with pytest.raises(Killed):
        save_checkpoint(tmp_path, _state(3))
    monkeypatch.setattr(checkpoint, "FAULT_HOOK", None)
    assert load_checkpoint(tmp_path / "latest.pt")["iteration"] == 2
    assert load_checkpoint(tmp_path / "previous.pt")["iteration"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt", "previous.pt"]  # no temporaries
    save_checkpoint(tmp_path, _state(3))  # and the next write rotates normally
    assert [load_checkpoint(tmp_path / n)["iteration"] for n in ("latest.pt", "previous.pt")] == [3, 2]


def test_resume_falls_back_to_previous_when_latest_is_gone_or_unreadable(tmp_path, capsys):
    save_checkpoint(tmp_path, _state(1))
    save_checkpoint(tmp_path, _state(2))
    latest = tmp_path / "latest.pt"
    latest.write_bytes(b"not a checkpoint")
    state, path = load_latest(tmp_path)
    assert (state["iteration"], path.name) == (1, "previous.pt")
    assert "latest.pt" in capsys.readouterr().err
    latest.unlink()
    assert find_latest(tmp_path).name == "previous.pt" and load_latest(tmp_path)[0]["iteration"] == 1
    (tmp_path / "previous.pt").write_bytes(b"broken too")
    with pytest.raises(CheckpointError, match="previous.pt"):
        load_latest(tmp_path)
    assert load_latest(tmp_path / "empty") is None


class _NotATensor:
    pass


def test_a_checkpoint_with_pickled_objects_is_refused_without_torchs_unsafe_advice(tmp_path):
    torch.save({"format": 1, "student": _NotATensor()}, tmp_path / "latest.pt")
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(tmp_path / "latest.pt")
    assert "holds objects other than tensors" in str(info.value)
    assert "weights_only=False" not in str(info.value)
