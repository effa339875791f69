"""Config loading: every bad value is refused with the dotted key and the expected form."""

import re
from pathlib import Path

import pytest

from byot_ray.config import (Config, ConfigError, flatten, get_dotted, key_reference, load_config, parse_override,
                             to_dict)
from byot_ray.envs.suites import resolve_games

ROOT = Path(__file__).resolve().parent.parent


# The paper's suites as the shared reference lists them (beside the repository); a clean
# clone without it reads the package's copy, which must then agree where both exist.
SHARED_SUITES = ROOT.parent / "shared" / "reference" / "suites.csv"
PACKAGE_SUITES = ROOT / "byot_ray" / "data" / "reference" / "suites.csv"
MINATAR5 = ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]


def _reference_suite(name: str) -> list[str]:
    rows = {}
    for path in (SHARED_SUITES, PACKAGE_SUITES):
        if path.exists():
            rows[path] = dict(line.split(",", 1) for line in path.read_text().splitlines()[1:] if line)
    assert len({tuple(sorted(r.items())) for r in rows.values()}) == 1, "the package's suites.csv differs from shared/"
    return next(iter(rows.values()))[name].split()


def _iteration_steps(c) -> int:
    """Env steps per game in one BYOT iteration: N_F updates x horizon x envs."""
    return c.finetune.updates * c.ppo.horizon * c.envs.num_envs


def _is_smoke(c):
    """The tests' run: MinAtar, tiny sizes, two iterations end to end, its own experiment."""
    assert (c.suite, c.model.kind) == ("minatar5", "minatar_cnn") and resolve_games(c.suite, c.games) == MINATAR5
    assert (c.envs.num_envs, c.envs.eval_num_envs, c.ppo.horizon, c.finetune.updates) == (8, 4, 16, 2)
    assert (c.distill.steps, c.distill.minibatches, c.eval.episodes, c.eval.every_iterations) == (4, 4, 4, 1)
    assert c.env_steps_per_game == 2 * _iteration_steps(c) == 512  # two iterations
    assert c.envs.minatar.max_episode_steps == 24 and c.mlflow.experiment == "byot_ray_smoke"


def _is_minatar5(c):
    """BYOT on the 5 MinAtar games with the PPO tuned for MinAtar (docs/ppo_minatar.md), not Table I's."""
    assert (c.suite, c.model.kind, c.env_steps_per_game) == ("minatar5", "minatar_cnn", 2_000_000)
    assert resolve_games(c.suite, c.games) == _reference_suite("minatar5") == MINATAR5
    assert (c.ppo.clip, c.ppo.gamma, c.ppo.minibatches, c.finetune.lr, c.ppo.gae_lambda) == (0.2, 0.999, 8, 1e-3, 0.8)  # tuned
    assert (c.ppo.horizon, c.ppo.epochs, c.ppo.ent_coef, c.ppo.vf_coef) == (128, 4, 0.01, 0.5)
    assert (c.envs.num_envs, c.envs.eval_num_envs, c.finetune.updates) == (64, 16, 10)
    assert _iteration_steps(c) == 81_920
    assert (c.distill.steps, c.distill.minibatches, c.distill.lr) == (100, 64, 5e-4)  # Table I's N_D
    assert c.envs.minatar.sticky_action_prob == c.envs.minatar_eval_sticky_action_prob == 0.1
    assert c.envs.minatar.channels == 10 and not c.finetune.keep_optimizer_state


def _is_default(c):
    """What ``make run`` trains: minatar5 for 6 iterations, N_D 300, Adam kept across spawns."""
    assert (c.suite, c.model.kind) == ("minatar5", "minatar_cnn") and resolve_games(c.suite, c.games) == MINATAR5
    assert (c.ppo.clip, c.ppo.gamma, c.ppo.minibatches, c.finetune.lr, c.ppo.gae_lambda) == (0.2, 0.999, 8, 1e-3, 0.8)  # minatar5's PPO
    assert c.env_steps_per_game == 6 * _iteration_steps(c) == 491_520
    assert c.distill.steps == 300 and c.finetune.keep_optimizer_state
    assert (c.eval.every_iterations, c.eval.episodes) == (3, 32)
    makefile = (ROOT / "Makefile").read_text()
    assert "\t.venv/bin/python -m byot_ray.main $(ARGS)\n" in makefile  # no --config: this file
    from byot_ray.main import find_config

    assert Path(find_config(None)).parts[-2:] == ("configs", "default.yaml")


def _is_atari40(c):
    """The paper's online BYOT: its 40 games (Sec. V), Table I's hyperparameters (the next test: every value)."""
    assert (c.suite, c.games, c.model.kind) == ("atari40", [], "nature_cnn")
    assert len(_reference_suite("atari40")) == 40 and resolve_games(c.suite, c.games) == _reference_suite("atari40")
    assert (c.env_steps_per_game, c.envs.num_envs, c.ppo.horizon, c.finetune.updates) == (200_000_000, 128, 128, 100)
    assert (c.ppo.clip, c.ppo.gamma, c.finetune.lr, c.distill.steps, c.distill.minibatches) == (0.1, 0.99, 2.5e-4, 100, 64)


def _is_atari18(c):
    """The ablations' 18 games (Table IV) with Table V's budget, envs and horizon."""
    assert (c.suite, c.games, c.model.kind) == ("atari18", [], "nature_cnn")
    assert len(_reference_suite("atari18")) == 18 and resolve_games(c.suite, c.games) == _reference_suite("atari18")
    assert (c.env_steps_per_game, c.envs.num_envs, c.envs.eval_num_envs, c.ppo.horizon) == (50_000_000, 64, 32, 64)
    assert (c.ppo.clip, c.ppo.gamma, c.finetune.updates, c.finetune.lr, c.distill.steps) == (0.1, 0.99, 100, 2.5e-4, 100)


PURPOSE = {"default": _is_default, "smoke": _is_smoke, "minatar5": _is_minatar5, "atari40": _is_atari40,
           "atari18": _is_atari18}


def test_every_shipped_config_has_its_purpose_checked():
    assert sorted(p.stem for p in (ROOT / "configs").glob("*.yaml")) == sorted(PURPOSE)


@pytest.mark.parametrize("name", sorted(PURPOSE))
def test_every_shipped_config_loads(name):
    """Each shipped config loads, is BYOT, and holds what it is for (its docstring)."""
    cfg = load_config(ROOT / "configs" / f"{name}.yaml")
    assert cfg.algo == "byot"
    PURPOSE[name](cfg)


def test_atari40_is_the_papers_table_i_and_iii():
    c = load_config(ROOT / "configs/atari40.yaml")
    assert (c.envs.num_envs, c.envs.eval_num_envs, c.ppo.horizon, c.ppo.epochs, c.ppo.minibatches) == (128, 32, 128, 4, 4)
    assert (c.ppo.clip, c.ppo.ent_coef, c.ppo.vf_coef, c.ppo.gamma, c.ppo.gae_lambda) == (0.1, 0.01, 0.5, 0.99, 0.95)
    assert (c.finetune.updates, c.finetune.lr, c.finetune.max_grad_norm, c.finetune.buffer_rollouts) == (100, 2.5e-4, 0.5, 1)
    assert (c.distill.steps, c.distill.minibatches, c.distill.lr) == (100, 64, 5e-4)
    assert c.env_steps_per_game == 200_000_000 and c.model.kind == "nature_cnn"
    t, e = c.envs.atari_train, c.envs.atari_eval
    assert t.episodic_life and t.reward_clip and not e.episodic_life and not e.reward_clip
    for s in (t, e):
        assert (s.stack_num, s.frame_skip, s.noop_max, s.max_episode_steps, s.img_height) == (4, 4, 30, 27000, 84)
        assert s.full_action_space and s.use_fire_reset and s.use_inter_area_resize and s.repeat_action_probability == 0


def test_atari18_changes_only_table_v():
    a40, a18 = load_config(ROOT / "configs/atari40.yaml"), load_config(ROOT / "configs/atari18.yaml")
    assert (a18.suite, a18.env_steps_per_game, a18.envs.num_envs, a18.ppo.horizon) == ("atari18", 50_000_000, 64, 64)
    d40, d18 = flatten(to_dict(a40)), flatten(to_dict(a18))
    assert {k for k in d40 if d40[k] != d18[k]} == {"suite", "env_steps_per_game", "envs.num_envs", "ppo.horizon"}


def test_overrides_are_dotted_and_typed():
    cfg = load_config(ROOT / "configs/smoke.yaml", ["ppo.clip=0.2", "games=[breakout, seaquest]",
                                                    "envs.atari_eval.noop_max=5", "max_iterations=3"])
    assert cfg.ppo.clip == 0.2 and cfg.games == ["breakout", "seaquest"] and cfg.max_iterations == 3
    assert cfg.envs.atari_eval.noop_max == 5
    assert cfg.envs.atari_eval.episodic_life is False  # the section keeps its own defaults
    assert load_config(overrides=["env_steps_per_game=2e8"]).env_steps_per_game == 200_000_000


@pytest.mark.parametrize("override, message", [
    ("ppo.clipp=0.2", r"ppo\.clipp: unknown key; did you mean clip"),
    ("ppo.clip=abc", r"ppo\.clip: expected a number, got 'abc'"),
    ("ppo.epochs=1.5", r"ppo\.epochs: expected an integer"),
    ("envs.num_envs=0", r"envs\.num_envs: expected a value in \[1, 872\]"),
    ("ppo.gamma=1.5", r"ppo\.gamma: expected a value in \[0, 1\]"),
    ("algo=dqn", r"algo: expected one of 'byot'"),
    ("model.kind=vit", r"model\.kind: expected one of"),
    ("ppo=3", r"ppo: expected a mapping"),
    ("ppo.norm_adv=maybe", r"ppo\.norm_adv: expected true/false"),
    ("ppo.minibatches=3", r"ppo\.minibatches: .* not divisible by 3"),
    ("envs.atari_eval.reward_clip=true", r"envs\.atari_eval\.reward_clip: evaluation reports"),
    ("algo=offline", r"algo: 'offline' was removed: algo=offline_pd distils from the same experts.*set algo=offline_pd"),
    ("ppo.target_kl=0", r"ppo\.target_kl: expected null \(no early stop\) or a value in \(0, 100\]"),
    ("ppo.target_kl=-0.1", r"ppo\.target_kl: expected null \(no early stop\)"),
    ("ppo.clip=.inf", r"ppo\.clip: expected a finite number, got inf"),
    ("finetune.lr=.nan", r"finetune\.lr: expected a finite number, got nan"),
    ("ppo.target_kl=.nan", r"ppo\.target_kl: expected a finite number"),
    ("envs.minatar.sticky_action_prob=.nan", r"envs\.minatar\.sticky_action_prob: expected a finite number"),
    ("distill.max_grad_norm=-1", r"distill\.max_grad_norm: expected null \(no clipping\) or a value in \(0, 1000000\]"),
    ("distill.max_grad_norm=0", r"distill\.max_grad_norm: expected null"),
    ("runtime.num_cpus=-1", r"runtime\.num_cpus: expected null \(all cores\) or a value in \[1, 4096\]"),
    ("runtime.num_cpus=0", r"runtime\.num_cpus: expected null"),
    ("finetune.buffer_rollouts=3", r"finetune\.buffer_rollouts: expected at most finetune\.updates"),
    ("noequals", r"expected key=value"),
])
def test_bad_values_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(ROOT / "configs/smoke.yaml", [override])


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("ppo: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    bad.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="mapping at the top level"):
        load_config(bad)
    bad.write_text("!!python/object/apply:os.system ['echo unsafe']\n")
    with pytest.raises(ConfigError):  # safe_load refuses python tags
        load_config(bad)


def test_parse_override_reads_yaml_values():
    assert parse_override("a.b=[1, 2]") == ("a.b", [1, 2])
    assert parse_override("x=null") == ("x", None)


def test_a_model_that_cannot_take_the_observations_is_refused_before_ray_starts(tmp_path):
    import ray

    from byot_ray.algorithms.loop import train

    cfg = load_config(ROOT / "configs/smoke.yaml", ["model.kind=nature_cnn", f"output_dir={tmp_path}"])
    with pytest.raises(ConfigError, match=r"model\.kind: .*nature_cnn"):
        train(cfg, progress=False)
    assert not ray.is_initialized()


def test_default_run_distils_longer_than_the_papers_n_d_and_keeps_the_teachers_adam():
    """default.yaml is minatar5 with N_D = 300 and each teacher's Adam kept across spawns
    (both measured better there); minatar5 keeps the paper's 100 and fresh Adam."""
    import dataclasses

    d, m = load_config(ROOT / "configs/default.yaml"), load_config(ROOT / "configs/minatar5.yaml")
    assert (d.distill.steps, m.distill.steps) == (300, 100)
    assert (d.finetune.keep_optimizer_state, m.finetune.keep_optimizer_state) == (True, False)
    assert d.finetune == dataclasses.replace(m.finetune, keep_optimizer_state=True)
    assert d.ppo == m.ppo and d.model == m.model


@pytest.mark.parametrize("overrides, message", [
    (["algo=offline_pd", "expert_checkpoints={breakout: x.pt}", "ppo.target_kl=0.02"],
     r"ppo\.target_kl: algo=offline_pd runs no PPO updates"),
    (["algo=multitask_ppo", "finetune.keep_optimizer_state=true"],
     r"finetune\.keep_optimizer_state: algo=multitask_ppo spawns no teachers"),
    (["algo=ppo_experts", "finetune.keep_optimizer_state=true"], r"finetune\.keep_optimizer_state"),
])
def test_a_key_an_algorithm_cannot_honour_is_refused(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(ROOT / "configs/smoke.yaml", overrides)


def test_every_registered_algorithm_declares_its_actors_and_steps():
    from byot_ray import algorithms

    for name in algorithms.ALGORITHMS:
        cls = algorithms.get(name)
        extra = ["expert_checkpoints={breakout: x.pt}"] if name == "offline_pd" else []
        cfg = load_config(ROOT / "configs/smoke.yaml", [f"algo={name}", *extra])
        assert cls.name == name and cls.game_actor_for(cfg).role and cls.central_actor.role
        per_update = cfg.ppo.horizon * cfg.envs.num_envs  # 16 x 8
        want = cfg.finetune.buffer_rollouts if name == "offline_pd" else cfg.finetune.updates
        assert algorithms.steps_per_iteration(cfg) == want * per_update
    # offline teachers only collect, so they may keep more rollouts than N_F
    load_config(ROOT / "configs/smoke.yaml", ["algo=offline_pd", "expert_checkpoints={breakout: x.pt}",
                                              "finetune.buffer_rollouts=3"])


# --------------------------------------------------------------------------- every key, its bound

INTERVAL = re.compile(r"a value in ([\[(])(\S+), (\S+)([\])])")
REFERENCE = key_reference()
NUMERIC = [s for s in REFERENCE if s.type.split(" or ")[0] in ("int", "float")]
# what a value at a key's bound needs of the other keys to be accepted as a whole
COMPANIONS = {"distill.epochs": ["distill.steps=null"], "finetune.buffer_rollouts": ["finetune.updates=1024"]}
NULL_COMPANIONS = {"distill.steps": ["distill.epochs=1"], "distill.epochs": []}


def test_the_reference_lists_every_leaf_key_in_order_with_its_default_and_a_doc():
    assert [s.key for s in REFERENCE] == list(flatten(to_dict(Config())))
    assert [s.key for s in REFERENCE if not s.doc] == []
    assert [s.default for s in REFERENCE] == list(flatten(to_dict(Config())).values())
    unbounded = [s.key for s in NUMERIC if not INTERVAL.search(s.allowed)]
    assert unbounded == [], f"numeric keys without a bound: {unbounded}"
    assert [s.key for s in NUMERIC if not s.why] == []  # every bound says why


def _ends(spec):
    """(value, accepted?) just inside and just outside each end of ``spec``'s interval."""
    lo_open, lo, hi, hi_open = INTERVAL.search(spec.allowed).groups()
    lo, hi = float(lo), float(hi)
    integer = spec.type.startswith("int")
    step = 1 if integer else None
    cases = []
    for end, is_open, sign in ((lo, lo_open == "(", -1), (hi, hi_open == ")", +1)):
        d = step or max(abs(end) * 1e-6, 1e-9)
        inside, outside = (end - sign * d, end) if is_open else (end, end + sign * d)
        if integer:
            inside, outside = int(inside), int(outside)
        cases += [(inside, True), (outside, False)]
    return cases


@pytest.mark.parametrize("spec", NUMERIC, ids=lambda s: s.key)
def test_every_numeric_key_is_refused_by_name_outside_its_bound_at_both_ends(spec):
    extra = COMPANIONS.get(spec.key, [])
    interval = INTERVAL.search(spec.allowed).group(0)
    for value, accepted in _ends(spec):
        overrides = [*extra, f"{spec.key}={value!r}"]
        if accepted:
            assert get_dotted(load_config(overrides=overrides), spec.key) == value
        else:
            with pytest.raises(ConfigError, match=rf"^{re.escape(spec.key)}: expected .*{re.escape(interval)}"):
                load_config(overrides=overrides)
    if "null (" in spec.allowed:
        assert get_dotted(load_config(overrides=[*NULL_COMPANIONS.get(spec.key, extra), f"{spec.key}=null"]), spec.key) is None
    for special in re.findall(r"(-?\d+) \(", spec.allowed):
        assert get_dotted(load_config(overrides=[f"{spec.key}={special}"]), spec.key) == float(special)
