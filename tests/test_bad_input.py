"""Bad input is one line on stderr and exit code 2, before Ray starts and before an MLflow
run exists (no traceback, no FAILED run left behind)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from byot_ray.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parent.parent


def _cli(tmp_path, *overrides, env=None):
    return subprocess.run([sys.executable, "-m", "byot_ray.main", "--config", "configs/smoke.yaml", "--no-progress",
                           f"mlflow.tracking_uri=sqlite:///{tmp_path / 'm.db'}", *overrides],
                          cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env=None if env is None else {**os.environ, **env})


def _refused_before_ray(r, tmp_path, message):
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert message in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "plan:" not in r.stdout  # Ray was never started
    assert not (tmp_path / "m.db").exists()  # and no MLflow run was created


def test_a_config_whose_base_includes_itself(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b.yaml\nseed: 1\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match=r"base: includes itself"):
        load_config(tmp_path / "a.yaml")


def test_repeated_games_are_refused():
    with pytest.raises(ConfigError, match=r"games: each game once, got \['breakout'\]"):
        load_config(ROOT / "configs/smoke.yaml", ["games=[breakout, asterix, breakout]"])


@pytest.mark.subprocess
@pytest.mark.parametrize("case", ["mixed_suites", "unwritable_output_dir", "corrupt_expert", "no_cpp_compiler"])
def test_bad_input_is_refused_before_ray(tmp_path, case):
    out = [f"output_dir={tmp_path / 'runs'}"]
    if case == "mixed_suites":
        r = _cli(tmp_path, *out, "games=[breakout, Pong]")
        _refused_before_ray(r, tmp_path, "games: a suite cannot mix Atari and MinAtar games")
    elif case == "unwritable_output_dir":
        (tmp_path / "a_file").write_text("")
        r = _cli(tmp_path, f"output_dir={tmp_path / 'a_file' / 'runs'}")
        _refused_before_ray(r, tmp_path, "output_dir: cannot write run folders under")
    elif case == "no_cpp_compiler":  # model.compile without a compiler inductor can use
        r = _cli(tmp_path, *out, "model.compile=true", env={"CXX": str(tmp_path / "no-such-c++")})
        _refused_before_ray(r, tmp_path, "model.compile=true: torch.compile needs a C++ compiler")
        assert not (tmp_path / "runs").exists()  # no run folder either
    else:
        (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
        r = _cli(tmp_path, *out, "algo=offline_pd", "games=[breakout]", f"expert_checkpoints={{breakout: {tmp_path / 'broken.pt'}}}")
        _refused_before_ray(r, tmp_path, "broken.pt' cannot be read")


def test_resuming_with_a_changed_config_is_refused_naming_the_keys(tmp_path, capsys):
    import yaml

    from byot_ray.runtime.run_folder import check_resumed_config
    from byot_ray.runtime.tracking import public_config

    started = public_config(load_config(ROOT / "configs/smoke.yaml"))
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(started, sort_keys=False))
    same = public_config(load_config(ROOT / "configs/smoke.yaml", ["runtime.num_cpus=2", "env_steps_per_game=1024"]))
    check_resumed_config(tmp_path, same, force=False)  # where/how long it runs may change
    changed = public_config(load_config(ROOT / "configs/smoke.yaml", ["ppo.clip=0.3", "games=[breakout]"]))
    clip = re.escape(str(started["ppo"]["clip"]))  # smoke's (minatar5's) own value
    with pytest.raises(ConfigError, match=r"resume: .* another config \(games: \[\] -> \['breakout'\], "
                                          rf"ppo\.clip: {clip} -> 0\.3\).*checkpoint\.resume=force"):
        check_resumed_config(tmp_path, changed, force=False)
    check_resumed_config(tmp_path, changed, force=True)
    assert "resume forced despite changed keys: games, ppo.clip" in capsys.readouterr().out


def test_resuming_a_run_started_before_a_key_existed_accepts_only_its_default(tmp_path, capsys):
    """A byot_ray upgrade mid-run adds config keys: at their defaults they are not a change
    (the run had the default behaviour); set to anything else they are refused by name."""
    import yaml

    from byot_ray.runtime.run_folder import check_resumed_config
    from byot_ray.runtime.tracking import public_config

    started = public_config(load_config(ROOT / "configs/smoke.yaml"))
    del started["offline_pd"]["rows_per_read"], started["distill"]["stop_kl"]  # keys added since
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(started, sort_keys=False))
    check_resumed_config(tmp_path, public_config(load_config(ROOT / "configs/smoke.yaml")), force=False)
    assert ("resuming a run started before these keys existed (at their defaults now): "
            "distill.stop_kl, offline_pd.rows_per_read") in capsys.readouterr().out
    changed = public_config(load_config(ROOT / "configs/smoke.yaml", ["distill.stop_kl=0.01"]))
    with pytest.raises(ConfigError, match=r"another config \(distill\.stop_kl: None -> 0\.01\)"):
        check_resumed_config(tmp_path, changed, force=False)
