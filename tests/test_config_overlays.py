"""Config overlays: a few keys laid over any config (``load_config(overlays=...)``,
``python -m byot_ray.main --config FILE --overlay OVERLAY``), such as the method variants of
``configs/methods/``; refused with the file named where they cannot be used."""

from pathlib import Path

import pytest

from byot_ray import main
from byot_ray.config import ConfigError, load_config, read_overlay

ROOT = Path(__file__).resolve().parent.parent
METHODS = sorted((ROOT / "configs" / "methods").glob("*.yaml"))


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_overlays_are_laid_over_the_config_in_order_and_under_the_overrides(tmp_path):
    one = _write(tmp_path / "one.yaml", "distill:\n  steps: 300\nppo:\n  clip: 0.3\n")
    two = _write(tmp_path / "two.yaml", "distill:\n  steps: 1000\n  stop_kl: 0.0005\n")
    base = load_config(ROOT / "configs/minatar5.yaml")
    cfg = load_config(ROOT / "configs/minatar5.yaml", ["ppo.clip=0.25"], overlays=[one, two])
    assert (cfg.distill.steps, cfg.distill.stop_kl, cfg.ppo.clip) == (1000, 0.0005, 0.25)
    assert cfg.distill.lr == base.distill.lr and cfg.envs == base.envs  # the rest is the config's


@pytest.mark.parametrize("text, says", [
    ("base: minatar5.yaml\n", "cannot name a base"),
    ("- a\n- b\n", "expected a mapping"),
    ("distill:\n  stepz: 3\n", "distill.stepz: unknown key"),
    ("distill:\n  steps: many\n", "distill.steps: expected"),
    ("distill: [\n", "not valid YAML"),
])
def test_an_overlay_that_cannot_be_used_is_refused_naming_its_file(tmp_path, text, says):
    bad = _write(tmp_path / "bad.yaml", text)
    with pytest.raises(ConfigError, match=says) as err:
        load_config(ROOT / "configs/minatar5.yaml", overlays=[bad])
    assert "bad.yaml" in str(err.value)
    with pytest.raises(ConfigError, match="does not exist"):
        read_overlay(tmp_path / "missing.yaml")


def test_an_overlay_is_read_safely(tmp_path):
    """yaml.safe_load: a Python tag is an error, never an object."""
    bad = _write(tmp_path / "tag.yaml", "algo: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        read_overlay(bad)


@pytest.mark.parametrize("path", METHODS, ids=[p.stem for p in METHODS])
def test_every_method_overlay_loads_over_the_benchmark_configs(path):
    data = read_overlay(path)
    assert isinstance(data.get("algo"), str), f"{path.name} names no algo"
    for base in ("configs/minatar5.yaml", "configs/smoke.yaml"):
        assert load_config(ROOT / base, overlays=[path]).algo == data["algo"]


def test_main_takes_overlays_and_names_the_run_after_the_config_and_them():
    args = main.parse_args(["--config", "configs/minatar5.yaml", "--overlay", "configs/methods/byot_nd300.yaml",
                            "--overlay", "configs/methods/byot_bf16.yaml", "seed=3"])
    assert args.config == "configs/minatar5.yaml" and args.overrides == ["seed=3"]
    assert args.overlay == ["configs/methods/byot_nd300.yaml", "configs/methods/byot_bf16.yaml"]
    assert main.parse_args([]).overlay == []
    name = main.run_config_name("configs/minatar5.yaml", ["configs/methods/byot_nd300.yaml"])
    assert Path(name).stem == "minatar5+byot_nd300"
    assert main.run_config_name("configs/minatar5.yaml", []) == "configs/minatar5.yaml"


def test_main_reports_a_bad_overlay_as_a_config_error(tmp_path, capsys):
    bad = _write(tmp_path / "bad.yaml", "base: x.yaml\n")
    assert main.cli(["--config", str(ROOT / "configs/smoke.yaml"), "--overlay", str(bad)]) == 2
    assert "cannot name a base" in capsys.readouterr().err
