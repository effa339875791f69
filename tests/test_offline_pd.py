"""``algo=offline_pd`` end to end on a real local Ray at tiny budgets: expert -> dataset ->
student, and live teachers (one trained by RLlib's PPO, one a user's function)."""

import math
from pathlib import Path

import mlflow
import pytest
import torch

from byot_ray.algorithms.loop import train
from byot_ray.config import ConfigError, load_config
from byot_ray.dataset import ExpertDataset, collect
from byot_ray.envs import env_spec, settings_for
from byot_ray.learning.checkpoint import rng_state, save_checkpoint
from byot_ray.learning.models import build_model
from byot_ray.reporting.scoring import recovery_metrics
from conftest import sqlite_store, starts_ray

ROOT = Path(__file__).resolve().parent.parent
GAMES = ["breakout", "space_invaders"]


@pytest.fixture(scope="module")
@starts_ray
def ray_that_imports_this_file():
    """One local Ray for this module's runs (each joins it and gives back what it held);
    its workers can import this file, as a ``python:`` teacher's module must be."""
    from conftest import _one_local_ray

    yield from _one_local_ray({"PYTHONPATH": f"{Path(__file__).parent}:{ROOT}"})


def _cfg(tmp_path, *overrides):
    return load_config(ROOT / "configs/smoke.yaml", [
        f"output_dir={tmp_path / 'runs'}", f"mlflow.tracking_uri={sqlite_store(tmp_path / 'mlflow.db')}",
        "runtime.num_cpus=2", f"games=[{', '.join(GAMES)}]", "mlflow.report=false", *overrides])


def _expert(tmp_path, cfg, game, seed):
    """An expert checkpoint in the format algo=ppo_experts exports (an untrained network:
    the plumbing is under test here, not the expert)."""
    torch.manual_seed(seed)
    spec = env_spec(game, settings_for(cfg, game, train=True))
    model = build_model(cfg.model.kind, spec.obs_shape, spec.num_actions)
    return str(save_checkpoint(tmp_path / "experts" / game, {
        "student": model.state_dict(), "optimizer": {}, "iteration": 0, "env_steps_per_game": 0,
        "rng": rng_state(), "run_state": "{}"}))


def _metrics(out):
    client = mlflow.tracking.MlflowClient(tracking_uri=out["tracking_uri"])
    return client, client.get_run(out["mlflow_run_id"]).data.metrics


def test_expert_dataset_student(tmp_path, ray_that_imports_this_file):
    cfg = _cfg(tmp_path)
    experts = {g: _expert(tmp_path, cfg, g, i) for i, g in enumerate(GAMES)}
    root = collect(cfg, GAMES, experts, tmp_path / "ds", 8 * 16 * 3, say=lambda s: None)  # 3 files of 8 rows
    out = train(_cfg(tmp_path, "algo=offline_pd", f"offline_pd.dataset={root}"), progress=False)
    # each iteration reads one B_i of 1 x 16 x 8 transitions (8 rows) per game: 512 / 128 = 4 iterations,
    # the 4th in the dataset's second epoch
    assert out["iterations"] == 4 and out["env_steps_per_game"] == 512
    client, m = _metrics(out)
    ds = ExpertDataset(root)
    expert = {g: ds.expert_score(g) for g in GAMES}
    assert {f"eval/expert_score/{g}" for g in GAMES} <= set(m)
    assert all(m[f"eval/expert_score/{g}"] == expert[g] for g in GAMES)
    student = {g: m[f"eval/score/{g}"] for g in GAMES}
    want = recovery_metrics(student, expert, "ens", GAMES)
    for key, value in want.items():  # what was logged is the recovery of the logged scores
        assert m[key] == pytest.approx(value, rel=1e-9), key
    assert {"distill/kl/breakout", "distill/kl/space_invaders", "eval/ens_iqm"} <= set(m)
    history = client.get_metric_history(out["mlflow_run_id"], "perf/iteration_s")
    assert sorted(h.step for h in history) == [128, 256, 384, 512]


def test_recovery_known_answer():
    got = recovery_metrics({"breakout": 3.0, "freeway": 10.0}, {"breakout": 6.0, "freeway": 0.0}, "ens",
                           ["breakout", "freeway"])
    assert got["eval/recovery/breakout"] == 0.5 and "eval/recovery/freeway" not in got  # expert 0: no ratio
    assert got["eval/recovery_mean"] == 0.5
    from byot_ray.reporting.scoring import normalizer

    ens = normalizer(["breakout", "freeway"])
    assert got["eval/recovery_ens/breakout"] == pytest.approx(ens("breakout", 3.0) / ens("breakout", 6.0))
    # normalised recovery = (student - random) / (expert - random), whatever the expert reference
    from byot_ray.reporting import references

    r = references.minatar_reference_scores("random")["breakout"]
    assert got["eval/recovery_ens/breakout"] == pytest.approx((3.0 - r) / (6.0 - r))
    assert not math.isnan(got["eval/recovery_ens_mean"])


def user_teacher(game, spec):
    """A user's teacher: a plain function of the observations (documented in the README)."""
    def teacher(obs, game_ids=None):
        x = obs.float().flatten(1)
        return x[:, :spec.num_actions] * 0.1, x.mean(1)
    return teacher


def action_one_teacher(game, spec):
    """A teacher that plays action 1 (a logit margin of 60: never anything else)."""
    def teacher(obs, game_ids=None):
        logits = torch.zeros(obs.shape[0], spec.num_actions)
        logits[:, 1] = 60.0
        return logits, torch.full((obs.shape[0],), 7.0)
    return teacher


def test_student_driven_envs_play_the_students_action_and_keep_the_experts_labels(tmp_path):
    """Known answer: the expert always plays 1, the student (its policy head's bias) always
    2; with student_driven=0.5 and 8 envs, envs 0-3 play 2 and envs 4-7 play 1, and every
    state, the student's included, carries the expert's logits and value. The player is
    the plain class Ray runs; 0 driven envs is the expert's play as before."""
    from byot_ray.config import to_dict
    from byot_ray.batches.schema import decode_rows
    from byot_ray.learning.model_setup import ModelShape, make_model
    from byot_ray.runtime.offline_sources import ExpertPlayer

    teachers = "{breakout: 'python:test_offline_pd:action_one_teacher'}"
    cfg = _cfg(tmp_path, "algo=offline_pd", f"expert_checkpoints={teachers}", "games=[breakout]", "teachers.allow_code=true",
               "offline_pd.student_driven=0.5")
    shape = ModelShape.for_games(cfg, ["breakout"])
    student = make_model(cfg, shape)
    with torch.no_grad():
        student.policy_head.weight.zero_()
        student.policy_head.bias.zero_()
        student.policy_head.bias[2] = 60.0
    player = ExpertPlayer("breakout", 0, to_dict(cfg), shape, seed=3)
    assert player.driven == 4
    for it in range(2):
        _, table = player.next_batch(it, student.state_dict())
        rows = decode_rows(table, player.layout)
        T = player.layout.horizon
        actions = rows.actions.reshape(8, T)  # row r: env r's T steps
        assert (actions[:4] == 2).all() and (actions[4:] == 1).all()
        assert (rows.logits[:, 1] == 60.0).all() and (rows.values == 7.0).all()
    with pytest.raises(ValueError, match="needs the student's weights"):
        player.next_batch(2)

    expert_only = _cfg(tmp_path, "algo=offline_pd", f"expert_checkpoints={teachers}", "games=[breakout]",
                       "teachers.allow_code=true")
    a = ExpertPlayer("breakout", 0, to_dict(expert_only), shape, seed=3)
    assert a.driven == 0 and (decode_rows(a.next_batch(0)[1], a.layout).actions == 1).all()


def test_student_driven_live_run_and_resume(tmp_path, ray_that_imports_this_file):
    """End to end on Ray: live experts with half the envs played by the student, stopped
    after iteration 2 and resumed: it finishes the budget (a fresh play from the resumed
    iteration; not bit-identical by design, the earlier students being gone)."""
    cfg = _cfg(tmp_path)
    teachers = "{" + ", ".join(f"{g}: {_expert(tmp_path, cfg, g, i)}" for i, g in enumerate(GAMES)) + "}"
    common = ["algo=offline_pd", f"expert_checkpoints={teachers}", "offline_pd.student_driven=0.5"]
    cut = train(_cfg(tmp_path / "cut", *common, "max_iterations=2"), progress=False)
    assert cut["iterations"] == 2
    Path(cut["run_dir"], "DONE").unlink()
    resumed = train(_cfg(tmp_path / "cut", *common), progress=False)
    assert resumed["run_dir"] == cut["run_dir"] and resumed["iterations"] == 4
    _, m = _metrics(resumed)
    assert {"distill/kl/breakout", "eval/recovery_mean"} <= set(m)


def test_live_teachers_rllib_and_a_users_function(tmp_path, ray_that_imports_this_file):
    from byot_ray.rllib.expert import train_rllib_expert

    # a python: teacher's module must be importable where the actors run: this module's Ray
    # gives its workers a PYTHONPATH with it (module_ray)

    rl_cfg = load_config(ROOT / "configs/smoke.yaml", ["envs.num_envs=4", "ppo.horizon=32", "ppo.epochs=2",
                                                       "runtime.num_cpus=1"])
    rllib_ckpt = train_rllib_expert("breakout", rl_cfg, 2, str(tmp_path / "rllib"))
    teachers = f"{{breakout: 'rllib:{rllib_ckpt}', space_invaders: 'python:test_offline_pd:user_teacher'}}"
    out = train(_cfg(tmp_path, "algo=offline_pd", f"expert_checkpoints={teachers}", "teachers.allow_code=true"),
                progress=False)
    assert out["iterations"] == 4  # live: 1 x 16 x 8 transitions played per game per iteration
    _, m = _metrics(out)
    assert {"eval/expert_score/breakout", "eval/expert_score/space_invaders", "distill/kl/breakout",
            "train/return/breakout"} <= set(m)
    assert any(k.startswith("eval/recovery") for k in m)


def test_live_experts_resume_bit_identically(tmp_path, ray_that_imports_this_file):
    """A live run stopped after its iteration-2 checkpoint and resumed distils exactly what an
    uninterrupted run does (its players replay their first 2 iterations, unshipped): the
    same final student, bit for bit, and the same scores."""
    cfg = _cfg(tmp_path)
    teachers = "{" + ", ".join(f"{g}: {_expert(tmp_path, cfg, g, i)}" for i, g in enumerate(GAMES)) + "}"
    common = ["algo=offline_pd", f"expert_checkpoints={teachers}"]
    whole = train(_cfg(tmp_path / "whole", *common), progress=False)
    cut = train(_cfg(tmp_path / "cut", *common, "max_iterations=2"), progress=False)
    assert cut["iterations"] == 2
    Path(cut["run_dir"], "DONE").unlink()  # as if the driver had died after its iteration-2 checkpoint
    resumed = train(_cfg(tmp_path / "cut", *common), progress=False)
    assert resumed["run_dir"] == cut["run_dir"] and resumed["iterations"] == whole["iterations"] == 4

    def student(out):
        return torch.load(Path(out["run_dir"]) / "latest.pt", weights_only=True)["student"]

    a, b = student(whole), student(resumed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert resumed["rows"] == whole["rows"]


@pytest.mark.parametrize("overrides,message", [
    (["algo=offline_pd"], r"offline_pd\.dataset: algo=offline_pd needs a dataset"),
    (["algo=offline_pd", "offline_pd.dataset=x", "expert_checkpoints={breakout: x.pt}"],
     r"expert_checkpoints: algo=offline_pd reads its experts' data from offline_pd\.dataset"),
    (["algo=offline_pd", "offline_pd.dataset=x", "offline_pd.student_driven=0.5"],
     r"offline_pd\.student_driven: the student can only play beside live experts"),
    (["algo=offline_pd", "expert_checkpoints={breakout: x.pt}", "offline_pd.student_driven=1.5"],
     r"offline_pd\.student_driven: expected a value in \[0, 1\]"),
    (["algo=offline", "expert_checkpoints={breakout: x.pt}"],  # an older config: told what replaces it
     r"algo: 'offline' was removed: algo=offline_pd distils from the same experts"),
])
def test_config_refusals(tmp_path, overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(ROOT / "configs/smoke.yaml", overrides)


def test_bad_teacher_or_dataset_fails_before_ray(tmp_path):
    with pytest.raises(ConfigError, match=r"offline_pd\.dataset: .*no dataset\.json"):
        train(_cfg(tmp_path, "algo=offline_pd", f"offline_pd.dataset={tmp_path}"), progress=False)
    with pytest.raises(ConfigError, match=r"expert_checkpoints\.breakout: .*does not exist"):
        train(_cfg(tmp_path, "algo=offline_pd", f"expert_checkpoints={{breakout: {tmp_path / 'no.pt'}, "
                                                f"space_invaders: {tmp_path / 'no.pt'}}}"), progress=False)


def test_annealed_lr_falls_by_the_budget_and_resumes_bit_identically(tmp_path, ray_that_imports_this_file):
    """distill.anneal_lr on a live run of 4 iterations: the student distils at lr x 1, 3/4,
    1/2, 1/4 (known answer, logged as distill/lr), and a run cut after iteration 2 and
    resumed ends with the uninterrupted run's student, bit for bit."""
    cfg = _cfg(tmp_path)
    teachers = "{" + ", ".join(f"{g}: {_expert(tmp_path, cfg, g, i)}" for i, g in enumerate(GAMES)) + "}"
    lr = 2.0 ** -11
    common = ["algo=offline_pd", f"expert_checkpoints={teachers}", "distill.anneal_lr=true", f"distill.lr={lr}"]
    whole = train(_cfg(tmp_path / "whole", *common), progress=False)
    client, _ = _metrics(whole)
    history = client.get_metric_history(whole["mlflow_run_id"], "distill/lr")
    assert [h.value for h in sorted(history, key=lambda h: h.step)] == [lr, 0.75 * lr, 0.5 * lr, 0.25 * lr]
    cut = train(_cfg(tmp_path / "cut", *common, "max_iterations=2"), progress=False)
    Path(cut["run_dir"], "DONE").unlink()
    resumed = train(_cfg(tmp_path / "cut", *common), progress=False)
    assert resumed["iterations"] == whole["iterations"] == 4

    def student(out):
        return torch.load(Path(out["run_dir"]) / "latest.pt", weights_only=True)["student"]

    a, b = student(whole), student(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
