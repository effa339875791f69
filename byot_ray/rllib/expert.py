"""A single-game expert trained by RLlib's PPO on exactly our env settings and our network
(``byot_ray.rllib.module.ActorCriticRLModule``); the RLModule it saves is a teacher
through ``byot_ray.rllib.teacher.RLlibTeacher``.

    python -m byot_ray.rllib_expert --config configs/smoke.yaml --game breakout \\
        --iterations 10 --out experts/rllib [key=value ...]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import ray
import torch
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from byot_ray.config import Config, ConfigError, load_config
from byot_ray.envs import UnknownGameError, env_spec, make_vec_env, settings_for
from byot_ray.rllib.module import ActorCriticRLModule
from byot_ray.rllib.teacher import module_checkpoint
from byot_ray.runtime.connect import UnreachableError, connect_ray
from byot_ray.runtime.planner import PlacementError
from byot_ray.seeding import train_seed


class ByotGymEnv(gym.Env):
    """One of our envs (``make_vec_env(game, 1, ...)``) as a gymnasium env, so RLlib samples
    exactly the frames, rewards and episode ends our own learners train on.

    Autoreset: after a done step our vec env starts the next episode on the following
    step, ignoring its action (``byot_ray.envs.base``); RLlib (gymnasium's vector env)
    calls ``reset()`` instead. So ``reset()`` after a done step takes that autoreset step
    and returns its observation: the next episode starts as it does for our learners (with
    Atari episodic life, a life loss ends an RLlib episode and the same game continues).
    ``reset(seed=s)`` (RLlib seeds each sub-env once, ``debugging(seed)`` + its index)
    builds a fresh vec env seeded ``s``; a ``reset()`` in mid-episode starts a new game.
    ``env_config``: ``game``, ``settings`` (``settings_for(cfg, game, train=True)``), ``seed``.
    """

    def __init__(self, env_config: dict):
        self.game = env_config["game"]
        self.settings = env_config["settings"]
        self.base_seed = int(env_config.get("seed", 0))
        spec = env_spec(self.game, self.settings)
        self.observation_space = gym.spaces.Box(0, 255, spec.obs_shape, np.uint8)
        self.action_space = gym.spaces.Discrete(spec.num_actions)
        self.vec = None
        self.done = False  # the last step ended an episode: the next vec step is an autoreset

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None or self.vec is None:
            if self.vec is not None:
                self.vec.close()
            seed = self.base_seed if seed is None else seed
            self.vec = make_vec_env(self.game, 1, self.settings, seed=seed)
            obs = self.vec.reset()
        elif self.done:
            obs, *_ = self.vec.step(np.zeros(1, np.int64))  # the autoreset step; its action is ignored
        else:
            obs = self.vec.reset()
        self.done = False
        return obs[0], {}

    def step(self, action):
        obs, reward, term, trunc = self.vec.step(np.array([action], np.int64))
        self.done = bool(term[0] or trunc[0])
        return obs[0], float(reward[0]), bool(term[0]), bool(trunc[0]), {}

    def close(self):
        if self.vec is not None:
            self.vec.close()


class AdamEpsPPOLearner(PPOTorchLearner):
    """RLlib's PPO learner with our Adam: ``finetune.adam_eps`` (RLlib's Adam has torch's 1e-8)."""

    def configure_optimizers_for_module(self, module_id, config=None):
        params = self.get_parameters(self.module[module_id])
        adam = torch.optim.Adam(params, eps=config.learner_config_dict["adam_eps"])
        self.register_optimizer(module_id=module_id, optimizer=adam, params=params,
                                lr_or_lr_schedule=config.lr)


def _refuse_unmapped(cfg: Config) -> None:
    """Settings our PPO honours and RLlib's cannot: refused rather than silently dropped."""
    if cfg.ppo.clip_vloss:
        raise ConfigError("ppo.clip_vloss: RLlib's PPO clips the squared value error, not the value "
                          "change; an RLlib expert needs ppo.clip_vloss=false")
    if cfg.ppo.target_kl is not None:
        raise ConfigError("ppo.target_kl: RLlib's PPO has no early stop on KL; set it to null")
    if not cfg.ppo.norm_adv:
        raise ConfigError("ppo.norm_adv: RLlib's PPO always standardises advantages; set it to true")
    if cfg.model.game_conditioning:
        raise ConfigError("model.game_conditioning: an RLlib expert plays one game; set it to false")


def rllib_ppo_config(game: str, cfg: Config, seed: int = 0) -> PPOConfig:
    """RLlib PPO on ``game`` with our network and env settings, hyperparameters from
    ``cfg.ppo`` / ``cfg.finetune``. Sampling and learning run in the driver process.

    Mapped differences: RLlib standardises advantages over the whole train batch (ours: per
    minibatch); RLlib's value loss has no 1/2, so ``vf_loss_coeff = vf_coef / 2``; RLlib's
    KL penalty and value-loss clip are off, as in ours (``ppo.clip_vloss=false``)."""
    _refuse_unmapped(cfg)
    ppo, ft = cfg.ppo, cfg.finetune
    batch = cfg.envs.num_envs * ppo.horizon
    env_seed = train_seed(seed, 0)  # sub-env i gets env_seed + i, as in our training range
    env_config = {"game": game, "settings": settings_for(cfg, game, train=True), "seed": env_seed}
    spec = RLModuleSpec(module_class=ActorCriticRLModule, model_config={"kind": cfg.model.kind})
    return (PPOConfig()
            .environment(ByotGymEnv, env_config=env_config)
            .env_runners(num_env_runners=0, num_envs_per_env_runner=cfg.envs.num_envs,
                         rollout_fragment_length=ppo.horizon)
            .learners(num_learners=0, learner_class=AdamEpsPPOLearner,
                      learner_config_dict={"adam_eps": ft.adam_eps})
            .training(lr=ft.lr, gamma=ppo.gamma, lambda_=ppo.gae_lambda, clip_param=ppo.clip,
                      use_kl_loss=False, vf_clip_param=math.inf, entropy_coeff=ppo.ent_coef,
                      vf_loss_coeff=ppo.vf_coef / 2, grad_clip=ft.max_grad_norm,
                      grad_clip_by="global_norm", train_batch_size_per_learner=batch,
                      minibatch_size=batch // ppo.minibatches, num_epochs=ppo.epochs)
            .rl_module(rl_module_spec=spec)
            .debugging(seed=env_seed))


def _check_resources(config: PPOConfig) -> None:
    """RLlib builds its actors without waiting for resources: fail first, saying what is short."""
    need = sum(b.get("CPU", 0.0) for b in PPO.default_resource_request(config).bundles)
    have = ray.available_resources().get("CPU", 0.0)
    deadline = time.monotonic() + 10.0  # CPUs a job just gave back take a moment to show
    total = ray.cluster_resources().get("CPU", 0.0) if ray.is_initialized() else 0.0
    while have < need <= total and time.monotonic() < deadline:
        time.sleep(0.1)
        have = ray.available_resources().get("CPU", 0.0)
    if have < need:
        raise PlacementError(f"RLlib PPO needs {need:g} CPUs (main process, env runners, learners), "
                             f"Ray has {have:g} available (runtime.num_cpus or the cluster's)")


def train_rllib_expert(game: str, cfg: Config, iterations: int, out_dir: str, seed: int = 0,
                       verbose: bool = False) -> str:
    """Train RLlib's PPO for ``iterations`` train batches (``envs.num_envs x ppo.horizon`` env
    steps each; 0 saves the initial module), save the whole algorithm under ``out_dir`` and
    return the path of its RLModule checkpoint (what ``RLModule.from_checkpoint`` loads).
    Uses the running Ray, else starts one like ``byot_ray.main`` (and shuts it down)."""
    if iterations < 0:
        raise ValueError(f"iterations: expected a value >= 0, got {iterations}")
    config = rllib_ppo_config(game, cfg, seed)
    started = connect_ray(cfg)
    try:
        _check_resources(config)
        algo = config.build_algo()
        try:
            for i in range(iterations):
                result = algo.train()
                if verbose:
                    runners = result.get("env_runners", {})
                    print(f"iteration {i + 1}/{iterations}: env steps "
                          f"{runners.get('num_env_steps_sampled_lifetime', 0):.0f}, episode return "
                          f"{runners.get('episode_return_mean', float('nan')):.2f}", flush=True)
            path = algo.save_to_path(str(Path(out_dir).resolve()))
        finally:
            algo.stop()
    finally:
        if started:
            ray.shutdown()
    return module_checkpoint(path)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m byot_ray.rllib_expert",
        description="Train a single-game expert with RLlib's PPO on byot_ray's env settings and "
                    "network; prints the RLModule checkpoint path (for RLlibTeacher.from_checkpoint).")
    p.add_argument("--config", required=True, help="YAML config (env settings, ppo, finetune)")
    p.add_argument("--game", required=True)
    p.add_argument("--iterations", type=int, required=True,
                   help="RLlib train() calls, envs.num_envs x ppo.horizon env steps each")
    p.add_argument("--out", required=True, help="folder for the RLlib algorithm checkpoint")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="dotted overrides of any config key, e.g. envs.num_envs=16")
    return p.parse_args(argv)


def cli(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        cfg = load_config(args.config, args.overrides)
        path = train_rllib_expert(args.game, cfg, args.iterations, args.out, seed=args.seed, verbose=True)
    except (ConfigError, PlacementError, UnknownGameError, UnreachableError, ValueError) as exc:
        print(f"byot_ray.rllib_expert: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0
