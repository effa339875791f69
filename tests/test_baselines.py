"""The baselines at tiny budgets on a real local Ray, and PCGrad against hand values."""

import json
import time
from pathlib import Path

import mlflow
import pytest
import torch

from byot_ray.algorithms.loop import train
from byot_ray.config import load_config
from byot_ray.learning.multitask import pcgrad_combine
from conftest import assert_spread_evaluation_is_the_evaluators, sqlite_store

ROOT = Path(__file__).resolve().parent.parent
GAMES = "games=[breakout, space_invaders]"


def _cfg(tmp_path, *overrides):
    return load_config(ROOT / "configs/smoke.yaml", [
        f"output_dir={tmp_path / 'runs'}", f"mlflow.tracking_uri={sqlite_store(tmp_path / 'mlflow.db')}",
        "runtime.num_cpus=2", GAMES, "mlflow.report=false", *overrides])


def _keys(out):
    client = mlflow.tracking.MlflowClient(tracking_uri=out["tracking_uri"])
    return set(client.get_run(out["mlflow_run_id"]).data.metrics)


def test_pcgrad_projects_conflicting_gradients():
    g1, g2 = torch.tensor([1.0, 0.0]), torch.tensor([-1.0, 1.0])
    # g1 . g2 = -1 < 0: g1' = g1 - (-1/2) g2 = [.5, .5]; g2' = g2 - (-1/1) g1 = [0, 1]
    assert pcgrad_combine([g1, g2]).tolist() == pytest.approx([0.5, 1.5])
    g3 = torch.tensor([1.0, 1.0])  # no conflict with g1: plain sum
    assert pcgrad_combine([g1, g3]).tolist() == pytest.approx([2.0, 1.0])


@pytest.mark.parametrize("algo", ["multitask_ppo", "pcgrad", "centroid"])
def test_shared_network_baselines_run_and_log(tmp_path, algo, module_ray):
    out = train(_cfg(tmp_path, f"algo={algo}"), progress=False)
    keys = _keys(out)
    for g in ("breakout", "space_invaders"):
        assert {f"eval/score/{g}", f"eval/ens/{g}", f"train/return/{g}"} <= keys
    assert "eval/ens_iqm" in keys and out["env_steps_per_game"] == 512
    if algo == "pcgrad":
        assert "learner/conflict_fraction" in keys


def test_ppo_experts_feed_offline_distillation(tmp_path, module_ray):
    experts = train(_cfg(tmp_path, "algo=ppo_experts"), progress=False)
    exported = {g: Path(experts["run_dir"]) / "experts" / g / "latest.pt" for g in ("breakout", "space_invaders")}
    assert all(p.exists() for p in exported.values())
    # each expert's own weights, its last evaluation played on its own actor (eval.spread)
    evaluation = json.loads((Path(experts["run_dir"]) / "evaluation.json").read_text())
    assert_spread_evaluation_is_the_evaluators(experts["run_dir"], evaluation, "expert")
    ckpts = "{" + ", ".join(f"{g}: {p}" for g, p in exported.items()) + "}"
    out = train(_cfg(tmp_path, "algo=offline_pd", f"expert_checkpoints={ckpts}"), progress=False)
    keys = _keys(out)
    assert {"distill/kl/breakout", "eval/score/space_invaders", "eval/ens_iqm", "eval/expert_score/breakout"} <= keys
    # live experts only play: buffer_rollouts x horizon x envs = 1 x 16 x 8 per iteration
    assert out["iterations"] == 4
    # both runs joined this module's Ray, and each gave back its actors and placement group
    import ray
    from ray.util.placement_group import placement_group_table

    assert {pg["state"] for pg in placement_group_table().values()} == {"REMOVED"}
    deadline = time.time() + 30  # Ray's resource view catches up within a heartbeat or two
    while ray.available_resources().get("CPU", 0.0) < 2.0 and time.time() < deadline:
        time.sleep(0.2)
    assert ray.available_resources().get("CPU", 0.0) == 2.0  # no actor of theirs holds a CPU


def test_per_game_clipping_weighs_every_game_the_same():
    from byot_ray.learning.multitask import combine_game_gradients

    big, small = torch.tensor([3.0, 4.0]), torch.tensor([0.0, 0.1])  # norms 5 and 0.1
    per_game = combine_game_gradients([big, small], "sum", "per_game", 0.5)
    assert per_game.tolist() == pytest.approx([0.15, 0.25])  # mean of [0.3, 0.4] and [0, 0.1]
    summed = combine_game_gradients([big, small], "sum", "sum", 0.5)
    assert summed.tolist() == pytest.approx((torch.tensor([3.0, 4.1]) * 0.5 / (25.81 ** 0.5 + 1e-6)).tolist())
    # eight conflicting-free unit-norm games: per-game clipping keeps the step at their mean
    eye = list(torch.eye(8))
    assert combine_game_gradients(eye, "sum", "per_game", 0.5).tolist() == pytest.approx([0.5 / 8] * 8)
    assert combine_game_gradients(eye, "pcgrad", "per_game", 0.5).tolist() == pytest.approx([0.5 / 8] * 8)


def test_multigame_clip_is_refused_where_no_learner_combines_games():
    from byot_ray.config import ConfigError

    with pytest.raises(ConfigError, match="^finetune.multigame_clip: algo=byot does not combine"):
        load_config(ROOT / "configs/smoke.yaml", ["finetune.multigame_clip=sum"])
    assert load_config(ROOT / "configs/smoke.yaml", ["algo=pcgrad", "finetune.multigame_clip=sum"])
