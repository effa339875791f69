"""Checkpoints: atomic, weights_only-loadable, corrupt files refused by name."""

import random

import numpy as np
import pytest
import torch

from byot_ray.runtime.checkpoint import (CheckpointError, find_latest, load_checkpoint, rng_state,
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
