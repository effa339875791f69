"""Files and settings from someone else: what is data, what is code, what is kept secret,
and what cannot corrupt or hang a run. Real parts only: real modules, real Parquet files,
real MLflow stores, real processes."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from byot_ray.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parent.parent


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
    from byot_ray.envs import env_spec
    from byot_ray.runtime.common import settings_for
    from byot_ray.teachers import TeacherError, load_teacher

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
