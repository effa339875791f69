"""Throughput, side by side on one machine, in one run: writes benchmarks/results/throughput.json
and benchmarks/results/throughput.png.

    python benchmarks/throughput.py                        # every part (about an hour on 2 cores)
    python benchmarks/throughput.py --parts limit cleanrl  # some parts (limit cleanrl rllib byot)
    python benchmarks/throughput.py --tiny --out /tmp/t.json --plot /tmp/t.png   # a check that it runs
    python benchmarks/throughput.py --device cuda          # learners and inference on the GPU

What is measured (env steps/s, all games together; every figure the median of repeats;
each case in a fresh child process, so its threads and peak memory are its own):

* **limit**: our EnvPool Atari env (the Atari-40 training wrappers) stepped with random
  actions, and with our main network's inference (``torch.inference_mode``) added: what
  a rollout could reach.
* **cleanrl**: the peer. A PPO loop written here to CleanRL's ``ppo_atari_envpool.py``
  recipe (float observation buffer, ``Categorical`` sampling, GAE, 4 epochs x 4
  minibatches, clipped value loss, advantage normalisation, grad-norm clip 0.5; EnvPool
  with its default threads, torch with every core) at exactly our settings, once with our
  network (``nature_cnn``, 4.87M parameters: the ratio's denominator) and once with
  CleanRL's own (1.69M). N games: N such loops side by side on the same cores (each with
  ``cores // N`` threads), their aggregate. **MinAtar**: the same recipe on our MinAtar
  vector env (MinAtar has no EnvPool) with ``minatar_cnn`` and ``configs/minatar5.yaml``'s
  PPO settings, 64 envs x 128 steps, 1 to N games as N loops side by side:
  ``ratios.minatar_byot_vs_cleanrl`` is byot's MinAtar iteration (fine-tuning, shipping,
  distillation) over it, the workload every MinAtar learning run pays for.
* **rllib**: RLlib's PPO (new API stack, sampling and learning in one process as the
  CleanRL loop does) on the same env wrappers and batch sizes, with exactly our network
  (``byot_ray.rllib.module.ActorCriticRLModule``) and with RLlib's own catalog CNN
  (CleanRL's convolutions, a 512 head each for policy and value, 4.05M).
* **byot**: ``byot_ray.algorithms.loop.train`` on ``configs/atari40.yaml`` with 1, 2, 4, 8
  Atari games and ``configs/minatar5.yaml`` with 1, 2, 4, 5 MinAtar games: the
  fine-tuning phase alone and the whole iteration (fine-tune, ship, distil), evaluation
  off and on (overlapped), and a sweep of ``envs.num_envs``. Atari evaluations sample
  their actions (``eval.greedy=false``): a greedy untrained policy can stall a Breakout
  game until the 27,000-step cap, and the loop always evaluates after the last iteration. The first iteration of every
  run is a warm-up; the rest are the repeats.

``--bf16`` adds ``model.precision=bf16`` (bf16 autocast in the learners' forward/backward)
for 1 Atari game and the MinAtar games, and the CleanRL loop with the same autocast, so
``ratios.bf16`` has byot bf16 over the fp32 recipe and like for like over the bf16 recipe.

``--precision bf16`` runs every case's learners in bf16 autocast instead (byot's
``model.precision``, the CleanRL loops' updates; acting stays float32), so a second run
gives every ratio again at the other precision (``benchmarks/gpu_check.py`` runs both).

``--variants`` measures other learner settings the same way, each a name of ``_``-joined
parts: ``bf16`` (``model.precision=bf16``), ``fused`` (``model.fused_adam=true``: torch's
fused Adam), ``compile`` (``model.compile=true``: torch.compile of the updates' forward);
e.g. ``--variants fused fused_compile bf16_fused_compile``. Each runs for 1 Atari game and
the MinAtar games, beside the CleanRL loop with the same change (its update's forward
autocast / its Adam fused / its update's forward compiled), and ``ratios.<name>`` compares
it with the recipe as CleanRL writes it (fp32, default Adam, eager), like for like, and
with byot's defaults. ``--bf16`` is ``--variants bf16``.

``--interleave K`` adds K pairs of the two sides of the headline ratio, run alternately
(the 1-game CleanRL loop with our network, and byot's 1-game Atari iteration; pair k runs
the loop first when k is even, byot first when k is odd, so a machine that drifts over the
run biases neither side): ``interleaved`` holds every pair, and ``ratios.interleaved`` the
median of the pairs' ratios (iteration and fine-tuning phase over the loop). On a machine
whose speed drifts by 10-35% within minutes, this ratio, not one of two cases run far
apart, is the one to quote.

``ratios``: ``byot_vs_cleanrl`` (full iteration over the same-network CleanRL loop, per
number of games), ``byot_vs_rllib``, ``rollout_vs_limit`` (byot's rollout steps/s over the
env + inference limit), ``ray_layer_share`` (spawn, shipping and waiting as a share of an
iteration, measured and extrapolated to the paper's N_F = 100).
"""

from __future__ import annotations

import argparse
import atexit
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "throughput.json"
PLOT = ROOT / "benchmarks" / "results" / "throughput.png"
ATARI_GAMES = ("Breakout", "Pong", "SpaceInvaders", "Qbert", "Seaquest", "BeamRider", "Asterix", "Enduro")
MINATAR_GAMES = ("breakout", "asterix", "freeway", "seaquest", "space_invaders")
PARTS = ("limit", "cleanrl", "rllib", "byot")


# --------------------------------------------------------------------------- helpers


def cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def peak_rss_mb() -> float:
    from byot_ray.runtime.common import peak_rss_mb as rss

    return rss()


def atari_settings():
    """The Atari-40 training wrappers, as ``configs/atari40.yaml`` states them."""
    from byot_ray.config import load_config

    return load_config(ROOT / "configs/atari40.yaml").envs.atari_train


def our_network(game: str, device: str):
    from byot_ray.envs import env_spec
    from byot_ray.learning.models import build_model

    spec = env_spec(game, atari_settings())
    return build_model("nature_cnn", spec.obs_shape, spec.num_actions).to(device)


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


# --------------------------------------------------------------------------- child cases


def case_env(p: dict) -> dict:
    """Random-action env steps/s of our EnvPool env; with ``infer``, plus our network's
    forward pass and sampling per step (``torch.inference_mode``)."""
    import numpy as np
    import torch

    from byot_ray.envs import make_vec_env

    torch.set_num_threads(p["threads"])
    env = make_vec_env(p["game"], p["num_envs"], atari_settings(), seed=0, num_threads=p["env_threads"])
    model = our_network(p["game"], p["device"]) if p["infer"] else None
    rng = np.random.default_rng(0)
    obs = env.reset()
    env_s = infer_s = 0.0
    steps = 0
    runs = []
    for k in range(p["repeats"] + 1):  # the first is a warm-up
        start = time.perf_counter()
        for _ in range(p["steps"]):
            if model is not None:
                t = time.perf_counter()
                with torch.inference_mode():
                    logits, _ = model(torch.from_numpy(obs).to(p["device"]))
                    actions = torch.distributions.Categorical(logits=logits).sample().cpu().numpy()
                infer_s += time.perf_counter() - t
            else:
                actions = rng.integers(0, env.spec.num_actions, env.num_envs)
            t = time.perf_counter()
            obs, *_ = env.step(actions)
            env_s += time.perf_counter() - t
        if k:
            runs.append(p["steps"] * env.num_envs / (time.perf_counter() - start))
            steps += p["steps"] * env.num_envs
    return {"env_steps_per_s": _median(runs), "repeats": runs, "peak_rss_mb": peak_rss_mb()}


def _cleanrl_agent(num_actions: int):
    """CleanRL's Atari network: Nature CNN -> 512 -> (policy, value), orthogonal init."""
    import math

    import torch.nn as nn

    def init(layer, std=math.sqrt(2)):
        nn.init.orthogonal_(layer.weight, std)
        nn.init.zeros_(layer.bias)
        return layer

    class Agent(nn.Module):
        def __init__(self):
            super().__init__()
            self.body = nn.Sequential(init(nn.Conv2d(4, 32, 8, stride=4)), nn.ReLU(),
                                      init(nn.Conv2d(32, 64, 4, stride=2)), nn.ReLU(),
                                      init(nn.Conv2d(64, 64, 3, stride=1)), nn.ReLU(), nn.Flatten(),
                                      init(nn.Linear(64 * 7 * 7, 512)), nn.ReLU())
            self.pi = init(nn.Linear(512, num_actions), 0.01)
            self.v = init(nn.Linear(512, 1), 1.0)

        def forward(self, x):
            h = self.body(x / 255.0)
            return self.pi(h), self.v(h).squeeze(-1)

    return Agent()


class _OurNet:
    """Our network behind CleanRL's float-input convention (it scales uint8 itself; the
    recipe's buffer is float, so divide here as CleanRL's agent does)."""

    def __init__(self, model):
        self.model = model

    def __call__(self, x):
        return self.model(x / 255.0)

    def parameters(self):
        return self.model.parameters()


class _MinAtarGym:
    """Our MinAtar vector env behind the gymnasium vector API the recipe is written for."""

    def __init__(self, game: str, num_envs: int, seed: int):
        from types import SimpleNamespace

        from byot_ray.config import load_config
        from byot_ray.envs import make_vec_env, settings_for

        cfg = load_config(ROOT / "configs/minatar5.yaml")
        self.env = make_vec_env(game, num_envs, settings_for(cfg, game, train=True), seed=seed)
        self.action_space = SimpleNamespace(n=self.env.spec.num_actions)
        self.observation_space = SimpleNamespace(shape=tuple(self.env.spec.obs_shape))

    def reset(self):
        return self.env.reset(), {}

    def step(self, actions):
        obs, reward, term, trunc = self.env.step(actions)
        return obs, reward, term, trunc, {}


def case_cleanrl(p: dict) -> dict:
    """The CleanRL recipe at our settings; steps/s over ``updates`` timed updates after one
    warm-up update, with the time split into env stepping, inference and learning."""
    import envpool
    import numpy as np
    import torch
    import torch.nn as nn
    from dataclasses import asdict

    from byot_ray.config import load_config
    from byot_ray.learning.models import count_parameters

    torch.set_num_threads(p["threads"])
    torch.manual_seed(0)
    device = torch.device(p["device"])
    minatar = p.get("suite") == "minatar"
    ppo = load_config(ROOT / ("configs/minatar5.yaml" if minatar else "configs/atari40.yaml")).ppo
    n, T = p["num_envs"], p["horizon"]
    if minatar:  # no EnvPool for MinAtar: the loop steps our MinAtar vector env, as byot does
        envs = _MinAtarGym(p["game"], n, p.get("seed", 0))
    else:
        kwargs = dict(env_type="gymnasium", num_envs=n, seed=p.get("seed", 0), **asdict(atari_settings()))
        if p.get("env_threads"):
            kwargs["num_threads"] = p["env_threads"]
        envs = envpool.make(f"{p['game']}-v5", **kwargs)
    num_actions = envs.action_space.n
    if minatar:  # minatar_cnn on the 0/1 grids (no scaling), as byot's teachers
        from byot_ray.learning.models import build_model

        model = build_model("minatar_cnn", envs.observation_space.shape, num_actions).to(device)
        params = count_parameters(model)
        agent = model
    elif p["net"] == "cleanrl":
        agent = _cleanrl_agent(num_actions).to(device)
        params = count_parameters(agent)
    else:
        model = our_network(p["game"], p["device"])
        params = count_parameters(model)
        agent = _OurNet(model)
    opt = torch.optim.Adam(agent.parameters(), lr=2.5e-4, eps=1e-5,  # the lr does not change the speed
                           **({"fused": True} if p.get("fused_adam") else {}))
    # compile: the update's forward through torch.compile, as byot_ray's model.compile does
    # (acting stays eager)
    learner = agent
    if p.get("compile"):
        learner = torch.compile(agent) if minatar or p["net"] == "cleanrl" else _OurNet(torch.compile(model))
    # precision "bf16": the update's forward in bf16 autocast, exactly as byot_ray's
    # model.precision=bf16 does (acting and the loss stay float32)
    autocast = torch.autocast(device_type=device.type, dtype=torch.bfloat16,
                              enabled=p.get("precision", "fp32") == "bf16")
    obs_shape = envs.observation_space.shape
    obs = torch.zeros((T, n) + obs_shape, device=device)
    actions = torch.zeros((T, n), device=device)
    logprobs = torch.zeros((T, n), device=device)
    rewards = torch.zeros((T, n), device=device)
    dones = torch.zeros((T, n), device=device)
    values = torch.zeros((T, n), device=device)
    next_obs = torch.Tensor(envs.reset()[0]).to(device)
    next_done = torch.zeros(n, device=device)
    batch, mb = n * T, n * T // ppo.minibatches
    split = {"env_s": 0.0, "inference_s": 0.0, "learn_s": 0.0}
    per_update = []
    for update in range(p["updates"] + 1):  # update 0 is a warm-up
        start = time.perf_counter()
        for step in range(T):
            obs[step], dones[step] = next_obs, next_done
            t = time.perf_counter()
            with torch.no_grad():
                logits, value = agent(next_obs)
                dist = torch.distributions.Categorical(logits=logits)
                action = dist.sample()
                logprobs[step], values[step] = dist.log_prob(action), value
            actions[step] = action
            t2 = time.perf_counter()
            o, r, term, trunc, _info = envs.step(action.cpu().numpy())
            d = term | trunc
            t3 = time.perf_counter()
            rewards[step] = torch.tensor(r, device=device).view(-1)
            next_obs, next_done = torch.Tensor(o).to(device), torch.Tensor(d).to(device)
            if update:
                split["inference_s"] += t2 - t
                split["env_s"] += t3 - t2
        t = time.perf_counter()
        with torch.no_grad():
            next_value = agent(next_obs)[1]
            adv = torch.zeros_like(rewards)
            last = 0
            for s in reversed(range(T)):
                nonterminal = 1.0 - (next_done if s == T - 1 else dones[s + 1])
                nxt = next_value if s == T - 1 else values[s + 1]
                delta = rewards[s] + ppo.gamma * nxt * nonterminal - values[s]
                adv[s] = last = delta + ppo.gamma * ppo.gae_lambda * nonterminal * last
            returns = adv + values
        b_obs, b_act = obs.reshape((-1,) + obs_shape), actions.reshape(-1).long()
        b_logp, b_adv, b_ret, b_val = (x.reshape(-1) for x in (logprobs, adv, returns, values))
        idx = np.arange(batch)
        for _epoch in range(ppo.epochs):
            np.random.shuffle(idx)
            for s in range(0, batch, mb):
                i = idx[s:s + mb]
                with autocast:
                    logits, new_v = learner(b_obs[i])
                logits, new_v = logits.float(), new_v.float()
                dist = torch.distributions.Categorical(logits=logits)
                logratio = dist.log_prob(b_act[i]) - b_logp[i]
                ratio = logratio.exp()
                a = b_adv[i]
                a = (a - a.mean()) / (a.std() + 1e-8)
                pg = torch.max(-a * ratio, -a * torch.clamp(ratio, 1 - ppo.clip, 1 + ppo.clip)).mean()
                v_clipped = b_val[i] + torch.clamp(new_v - b_val[i], -ppo.clip, ppo.clip)
                v_loss = 0.5 * torch.max((new_v - b_ret[i]) ** 2, (v_clipped - b_ret[i]) ** 2).mean()
                loss = pg - ppo.ent_coef * dist.entropy().mean() + ppo.vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                opt.step()
        if update:
            split["learn_s"] += time.perf_counter() - t
            per_update.append(batch / (time.perf_counter() - start))
    steps = p["updates"] * batch
    total = sum(batch / s for s in per_update)
    return {"env_steps_per_s": steps / total, "repeats": per_update, "parameters": params,
            "precision": p.get("precision", "fp32"), "fused_adam": bool(opt.param_groups[0].get("fused")),
            "compile": learner is not agent,
            "split_s": split, "peak_rss_mb": peak_rss_mb(), "finished_at": time.time(),
            "started_at": time.time() - total}


def case_rllib(p: dict) -> dict:
    """RLlib's PPO (new API stack) on our EnvPool Atari env, one env per gymnasium env,
    ``num_envs`` of them in the local env runner, the learner in the same process."""
    import gymnasium as gym
    import numpy as np
    import ray
    import torch
    from dataclasses import asdict
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    torch.set_num_threads(p["threads"])
    settings = asdict(atari_settings())
    game = p["game"]

    ours = p["net"] == "ours"

    class EnvPoolAtari(gym.Env):
        """One EnvPool Atari env (our wrappers) as a gymnasium env: our uint8 [C, H, W]
        frames for our network; float channels-last for RLlib's own CNN encoder."""

        def __init__(self, config=None):
            import envpool

            seed = int((config or {}).get("seed", 0)) + int(getattr(config, "vector_index", 0))
            self.env = envpool.make(f"{game}-v5", env_type="gymnasium", num_envs=1, seed=seed,
                                    num_threads=1, **settings)
            c, h, w = self.env.observation_space.shape
            self.observation_space = (gym.spaces.Box(0, 255, (c, h, w), np.uint8) if ours
                                      else gym.spaces.Box(0.0, 1.0, (h, w, c), np.float32))
            self.action_space = gym.spaces.Discrete(self.env.action_space.n)

        def _obs(self, o):
            return o[0] if ours else np.transpose(o[0], (1, 2, 0)).astype(np.float32) / 255.0

        def reset(self, *, seed=None, options=None):
            o, _ = self.env.reset()
            return self._obs(o), {}

        def step(self, action):
            o, r, term, trunc, _ = self.env.step(np.array([action], dtype=np.int32))
            return self._obs(o), float(r[0]), bool(term[0]), bool(trunc[0]), {}

    started = not ray.is_initialized()  # the kept --tiny child has one Ray for all its cases
    if started:
        ray.init(num_cpus=cores(), include_dashboard=False, log_to_driver=False)
    register_env("byot_envpool_atari", lambda cfg: EnvPoolAtari(cfg))
    if ours:  # exactly our network, through byot_ray.rllib.module
        from ray.rllib.core.rl_module.rl_module import RLModuleSpec

        from byot_ray.rllib.module import ActorCriticRLModule

        module = dict(rl_module_spec=RLModuleSpec(module_class=ActorCriticRLModule,
                                                  model_config={"kind": "nature_cnn"}))
    else:  # RLlib's own catalog: CleanRL's convolutions, a 512 head each for policy and value
        nature = [[32, [8, 8], 4], [64, [4, 4], 2], [64, [3, 3], 1]]
        module = dict(model_config=DefaultModelConfig(conv_filters=nature, conv_activation="relu",
                                                      head_fcnet_hiddens=[512], vf_share_layers=True))
    ppo = p["ppo"]
    batch = p["num_envs"] * p["horizon"]
    config = (PPOConfig()
              .environment("byot_envpool_atari")
              .env_runners(num_env_runners=0, num_envs_per_env_runner=p["num_envs"],
                           rollout_fragment_length=p["horizon"])
              .learners(num_learners=0)
              .training(lr=2.5e-4, gamma=ppo["gamma"], lambda_=ppo["gae_lambda"], clip_param=ppo["clip"],
                        vf_clip_param=10.0, entropy_coeff=ppo["ent_coef"], vf_loss_coeff=ppo["vf_coef"],
                        grad_clip=0.5, train_batch_size_per_learner=batch,
                        minibatch_size=batch // ppo["minibatches"], num_epochs=ppo["epochs"])
              .rl_module(**module)
              .debugging(seed=0))
    algo = config.build_algo()
    module = algo.get_module()
    params = sum(x.numel() for x in module.parameters())
    runs = []
    algo.train()  # warm-up
    for _ in range(p["repeats"]):
        start = time.perf_counter()
        result = algo.train()
        steps = result["env_runners"]["num_env_steps_sampled"]
        runs.append(steps / (time.perf_counter() - start))
    algo.stop()
    if started:
        ray.shutdown()
    return {"env_steps_per_s": _median(runs), "repeats": runs, "parameters": int(params),
            "peak_rss_mb": peak_rss_mb()}


@functools.cache
def _process_store() -> str:
    """One MLflow store for every byot case in this process (a new store migrates its
    schema, ~4 s; the kept --tiny child runs several cases), removed at exit."""
    folder = tempfile.TemporaryDirectory(prefix="byot-throughput-mlflow-")
    atexit.register(folder.cleanup)
    return f"sqlite:///{folder.name}/mlflow.db"


def case_byot(p: dict) -> dict:
    """BYOT through ``byot_ray.algorithms.loop.train``; per iteration after the first the
    steps/s of the fine-tuning phase and of the whole iteration, and the time split."""
    import mlflow

    from byot_ray.algorithms.loop import train
    from byot_ray.config import load_config

    with tempfile.TemporaryDirectory() as tmp:
        overrides = [f"games=[{', '.join(p['games'])}]", f"max_iterations={p['iterations']}",
                     f"output_dir={tmp}/runs", f"mlflow.tracking_uri={_process_store()}",
                     "mlflow.report=false", "checkpoint.every_iterations=1000", "checkpoint.resume=false",
                     f"runtime.num_cpus={cores()}", *p["overrides"]]
        cfg = load_config(ROOT / p["config"], overrides)
        out = train(cfg, progress=False)
        client = mlflow.tracking.MlflowClient(out["tracking_uri"])

        def hist(key):
            ms = sorted(client.get_metric_history(out["mlflow_run_id"], key), key=lambda m: m.step)
            return [m.value for m in ms][1:]  # the first iteration is a warm-up

        from byot_ray.algorithms import steps_per_iteration

        per_iter = steps_per_iteration(cfg) * len(p["games"])
        it, ft = hist("perf/iteration_s"), hist("perf/finetune_s")
        parts = {k: hist(f"perf/{k}") for k in (
            "teacher_rollout_s", "teacher_inference_s", "teacher_update_s", "teacher_compute_s",
            "ship_s", "distill_s", "distill_step_s", "distill_measure_s")}
        res = {
            "env_steps_per_iteration": per_iter,
            "iteration_env_steps_per_s": _median([per_iter / s for s in it]),
            "finetune_env_steps_per_s": _median([per_iter / s for s in ft]),
            "rollout_env_steps_per_s_per_game": _median(
                [per_iter / len(p["games"]) / s for s in parts["teacher_rollout_s"]]),
            "repeats_iteration_s": it, "repeats_finetune_s": ft,
            "bytes_per_transition": _median(hist("perf/bytes_per_transition")),
            "peak_rss_mb": {"driver": peak_rss_mb(),
                            "teacher": max(hist("perf/peak_rss_mb/teacher") or [float("nan")]),
                            "distiller": max(hist("perf/peak_rss_mb/distiller") or [float("nan")])},
        }
        med = {k: _median(v) for k, v in parts.items()}
        iteration = _median(it)
        env = med["teacher_rollout_s"] - med["teacher_inference_s"]
        learn = med["teacher_compute_s"] - med["teacher_rollout_s"]
        distill = med["distill_step_s"] + med["distill_measure_s"]
        ship = med["ship_s"]
        waiting = max(iteration - (env + med["teacher_inference_s"] + learn + ship + distill), 0.0)
        res["split_s"] = {"env": env, "inference": med["teacher_inference_s"], "learning": learn,
                          "shipping": ship, "distillation": distill, "waiting": waiting}
        # the Ray layer: spawn + shipping + waiting, measured, and at the paper's N_F = 100
        # (fine-tuning scales with N_F; the Ray layer and distillation do not)
        ray_layer = ship + waiting
        nf = cfg.finetune.updates
        scale = 100.0 / nf
        res["ray_layer_s"] = ray_layer
        res["ray_layer_share"] = ray_layer / iteration
        res["ray_layer_share_at_nf100"] = ray_layer / (ray_layer + distill + scale * (env + med["teacher_inference_s"] + learn))
        res["finetune_updates"] = nf
        return res


def case_teacher(p: dict) -> dict:
    """byot_ray's ``Teacher`` actor class alone, on one Atari game: a spawn and
    ``updates`` PPO updates and its final batch (``Teacher.finetune``), after a 1-update
    warm-up, in this plain process (``in_ray`` false) or as a Ray actor of 1 CPU with the
    same torch threads, as the planner places a lone teacher. Beside the CleanRL loop it
    tells where the iteration's time goes: the fine-tuning code, the actor's process, or the
    rest of the run."""
    import torch

    from byot_ray.config import load_config, to_dict
    from byot_ray.learning.model_setup import ModelShape, make_model, state_dict_cpu
    from byot_ray.runtime.teacher import Teacher

    cfg = load_config(ROOT / "configs/atari40.yaml", [f"games=[{p['game']}]", *p["overrides"]])
    shape = ModelShape.for_games(cfg, [p["game"]])
    torch.manual_seed(0)
    weights = state_dict_cpu(make_model(cfg, shape))
    args = (p["game"], 0, to_dict(cfg), shape, 0, p["threads"], p["device"])
    if p["in_ray"]:
        import ray

        if not ray.is_initialized():  # --tiny's kept interpreter has one already
            ray.init(num_cpus=cores(), include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
        actor = ray.remote(Teacher).options(num_cpus=1).remote(*args)
        finetune = lambda n: ray.get(actor.finetune.options(num_returns=2).remote(weights, n)[0])  # noqa: E731
    else:
        teacher = Teacher(*args)
        finetune = lambda n: teacher.finetune(weights, n)[0]  # noqa: E731
    finetune(1)
    t = time.perf_counter()
    m = finetune(p["updates"])
    wall = time.perf_counter() - t
    if p["in_ray"]:
        ray.kill(actor)
    steps = p["updates"] * cfg.envs.num_envs * cfg.ppo.horizon
    return {"env_steps_per_s": steps / wall, "in_ray": p["in_ray"], "threads": p["threads"],
            "split_s": {"env": m["rollout_s"] - m["inference_s"], "inference": m["inference_s"],
                        "learning": m["update_s"] + m["relabel_s"], "rest": wall - m["rollout_s"] - m["update_s"] - m["relabel_s"]},
            "peak_rss_mb": peak_rss_mb()}


CASES = {"env": case_env, "cleanrl": case_cleanrl, "rllib": case_rllib, "byot": case_byot, "teacher": case_teacher}


def _start_child(case: str, params: dict) -> subprocess.Popen:
    """One case in a fresh interpreter (its own threads and peak memory)."""
    return _spawn_self(["--child", case, json.dumps(params)], stderr=subprocess.PIPE)


def _spawn_self(args: list[str], **popen) -> subprocess.Popen:
    """This script in a new interpreter that can import byot_ray and benchmarks."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, str(Path(__file__).resolve()), *args], stdout=subprocess.PIPE,
                            text=True, env=env, cwd=ROOT, **popen)


def _child_result(proc: subprocess.Popen, case: str, params: dict, timeout: float = 3600) -> dict:
    stdout, stderr = proc.communicate(timeout=timeout)
    lines = [line for line in stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"throughput case {case} {params} failed (exit {proc.returncode}):\n{stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def run_child(case: str, params: dict) -> dict:
    """Run one case in a fresh interpreter; returns its result dict (raises on failure)."""
    return _child_result(_start_child(case, params), case, params)


class Children:
    """How ``measure`` runs its cases one after another: each in a fresh interpreter (its
    own threads and peak memory), or with ``keep`` (``--tiny``: a check that every path
    runs, not a measurement) all in one kept interpreter with one Ray, which saves starting
    Python, torch, EnvPool and Ray again for each (~4-8 s a case); peak memory is then the
    kept one's."""

    def __init__(self, keep: bool):
        self.keep, self.proc, self.stderr = keep, None, None

    def __call__(self, case: str, params: dict) -> dict:
        if not self.keep:
            return run_child(case, params)
        if self.proc is None:
            self.stderr = tempfile.TemporaryFile("w+")
            self.proc = _spawn_self(["--child-loop"], stdin=subprocess.PIPE, stderr=self.stderr)
        self.proc.stdin.write(json.dumps([case, params]) + "\n")
        self.proc.stdin.flush()
        for line in self.proc.stdout:  # a case's own output (a run's table) comes first
            if line.startswith("RESULT "):
                return json.loads(line[len("RESULT "):])
        self.proc.wait()
        self.stderr.seek(0)
        raise RuntimeError(f"throughput case {case} {params} failed (exit {self.proc.returncode}):\n"
                           f"{self.stderr.read()[-3000:]}")

    def close(self) -> None:
        if self.proc is not None:
            self.proc.stdin.close()
            self.proc.wait(timeout=120)
            self.stderr.close()
            self.proc = None


def run_side_by_side(case: str, params: list[dict]) -> list[dict]:
    """Several children at once (N CleanRL loops sharing the cores)."""
    procs = [_start_child(case, p) for p in params]
    return [_child_result(proc, case, p) for proc, p in zip(procs, params)]


# --------------------------------------------------------------------------- the plan


def side_by_side_aggregate(kids: list[dict]) -> dict:
    """N loops run at once: their env steps over the span from the first start to the last
    finish (the aggregate a machine gives), and each loop's own rate and memory."""
    span = max(k["finished_at"] for k in kids) - min(k["started_at"] for k in kids)
    steps = sum(k["env_steps_per_s"] * (k["finished_at"] - k["started_at"]) for k in kids)
    return {"aggregate_env_steps_per_s": steps / span,
            "per_loop_env_steps_per_s": [k["env_steps_per_s"] for k in kids],
            "peak_rss_mb": [k["peak_rss_mb"] for k in kids]}


def sizes(args) -> dict:
    """How long each case runs; --tiny only checks that every path runs."""
    if args.tiny:
        return {"env_steps": 8, "repeats": 2, "cleanrl_updates": 1, "num_envs": 4, "horizon": 16,
                "byot_iterations": 2, "atari_overrides": ["envs.num_envs=4", "ppo.horizon=16", "finetune.updates=1",
                                                         "ppo.epochs=1", "ppo.minibatches=1", "distill.steps=2",
                                                         "eval.episodes=4", "envs.eval_num_envs=4", "eval.greedy=false",
                                                         "envs.atari_eval.max_episode_steps=50"],
                "minatar_overrides": ["envs.num_envs=4", "ppo.horizon=16", "finetune.updates=1", "distill.steps=2",
                                      "eval.episodes=4", "envs.eval_num_envs=4"], "minatar_num_envs": 4,
                "minatar_horizon": 16}
    return {"env_steps": 256, "repeats": args.repeats, "cleanrl_updates": args.cleanrl_updates or args.repeats, "num_envs": args.num_envs,
            "horizon": 128, "byot_iterations": args.repeats + 1,
            "atari_overrides": [f"envs.num_envs={args.num_envs}", f"finetune.updates={args.atari_updates}",
                                "eval.episodes=8", "envs.eval_num_envs=8", "eval.greedy=false"],
            "minatar_overrides": ["eval.episodes=64"], "minatar_num_envs": 64, "minatar_horizon": 128}


def measure(args) -> dict:
    run_case = Children(keep=args.tiny)
    try:
        return _measure(args, run_case)
    finally:
        run_case.close()


def _measure(args, run_case: Children) -> dict:
    n_cores, size = cores(), sizes(args)
    game, device = args.game, args.device
    res: dict = {"settings": {"game": game, "device": device, "precision": args.precision, "cores": n_cores,
                              "num_envs": size["num_envs"],
                              "horizon": size["horizon"], "repeats": size["repeats"],
                              "atari_finetune_updates": None if args.tiny else args.atari_updates}}
    t0 = time.time()
    say = (lambda *a: None) if args.quiet else (
        lambda *a: print(f"[throughput {time.time() - t0:6.0f}s]", *a, flush=True))
    # --precision reaches every learner: the CleanRL loops' updates (through ``base``) and byot's
    base = {"game": game, "device": device, "num_envs": size["num_envs"], "horizon": size["horizon"],
            "precision": args.precision}
    eval_off = ["eval.every_iterations=1000"]
    dev = ([] if device == "cpu" else ["runtime.teacher_gpus=-1"]) + [f"model.precision={args.precision}"]

    def cleanrl_ours(**extra) -> dict:
        """The headline ratio's denominator: the CleanRL loop with our network on every core."""
        return run_case("cleanrl", dict(base, net="ours", threads=n_cores, updates=size["cleanrl_updates"], **extra))

    def byot_atari(n_games: int, extra: list[str]) -> dict:
        """byot_ray's iteration on the first n Atari games, evaluation off unless ``extra`` sets it."""
        return run_case("byot", dict(config="configs/atari40.yaml", games=list(ATARI_GAMES[:n_games]),
                                     iterations=size["byot_iterations"],
                                     overrides=size["atari_overrides"] + eval_off + dev + extra))

    if "limit" in args.parts:
        say("limit: env, env + inference")
        res["limit"] = {
            "env": run_case("env", dict(base, threads=n_cores, env_threads=n_cores, infer=False,
                                         steps=size["env_steps"], repeats=size["repeats"])),
            "env_inference": run_case("env", dict(base, threads=n_cores, env_threads=n_cores, infer=True,
                                                   steps=size["env_steps"] // 4 or 1, repeats=size["repeats"])),
        }
    if "cleanrl" in args.parts:
        res["cleanrl"] = {}
        for net in ("ours", "cleanrl") if args.atari_games or args.byot_atari_games else ():
            say(f"cleanrl: {net} network")
            res["cleanrl"][net] = run_case("cleanrl", dict(base, net=net, threads=n_cores,
                                                            updates=size["cleanrl_updates"]))
        for name, v in variants(args).items():
            say(f"cleanrl: ours network, {name}")
            res["cleanrl"][f"ours_{name}"] = cleanrl_ours(**v)
        if args.minatar_games:  # the MinAtar peer: N loops of the recipe with minatar_cnn side by side
            res["cleanrl"]["minatar"] = {}
            for n in args.minatar_games:
                say(f"cleanrl: {n} MinAtar loop(s) side by side")
                mbase = dict(base, suite="minatar", net="minatar_cnn", num_envs=size["minatar_num_envs"],
                             horizon=size["minatar_horizon"], updates=size["cleanrl_updates"])
                if n == 1:
                    res["cleanrl"]["minatar"]["1"] = dict(run_case("cleanrl", dict(
                        mbase, game=MINATAR_GAMES[0], threads=n_cores)))
                    res["cleanrl"]["minatar"]["1"]["aggregate_env_steps_per_s"] = \
                        res["cleanrl"]["minatar"]["1"]["env_steps_per_s"]
                    continue
                res["cleanrl"]["minatar"][str(n)] = side_by_side_aggregate(run_side_by_side("cleanrl", [
                    dict(mbase, game=MINATAR_GAMES[k], seed=k, threads=max(1, n_cores // n)) for k in range(n)]))
        res["cleanrl"]["side_by_side"] = {}
        for n in args.atari_games:
            if n == 1:
                continue
            say(f"cleanrl: {n} loops side by side (ours)")
            res["cleanrl"]["side_by_side"][str(n)] = side_by_side_aggregate(run_side_by_side("cleanrl", [
                dict(base, net="ours", threads=max(1, n_cores // n), env_threads=1,
                     game=ATARI_GAMES[k % len(ATARI_GAMES)], seed=k, updates=size["cleanrl_updates"])
                for k in range(n)]))
    if "rllib" in args.parts:
        ppo = {k: getattr(_ppo(), k) for k in ("gamma", "gae_lambda", "clip", "ent_coef", "vf_coef", "epochs",
                                               "minibatches")}
        res["rllib"] = {}
        for net in ("ours",) if args.tiny else ("ours", "catalog"):
            say(f"rllib: {net} network")
            res["rllib"][net] = run_case("rllib", dict(base, net=net, threads=n_cores, ppo=ppo,
                                                        repeats=size["repeats"]))
    if "byot" in args.parts:
        res["byot"] = {"atari": {}, "minatar": {}, "atari_eval_on": {}, "atari_num_envs": {}}
        iters = size["byot_iterations"]
        for n in args.byot_atari_games or args.atari_games:
            say(f"byot: {n} Atari game(s)")
            res["byot"]["atari"][str(n)] = byot_atari(n, [])
        for name, v in variants(args).items():
            say(f"byot: 1 Atari game, {name}")
            res["byot"][f"atari_{name}"] = {"1": byot_atari(1, variant_overrides(v))}
        if args.one_thread_baseline:  # the plan before teachers' threads followed the phase
            say("byot: 1 Atari game, runtime.torch_threads=1")
            res["byot"]["atari_one_thread"] = {"1": byot_atari(1, ["runtime.torch_threads=1"])}
        if args.eval_on:
            say("byot: 1 Atari game, evaluation on")
            res["byot"]["atari_eval_on"]["1"] = run_case("byot", dict(
                config="configs/atari40.yaml", games=[ATARI_GAMES[0]], iterations=iters,
                overrides=size["atari_overrides"] + ["eval.every_iterations=1"] + dev))
        for num_envs in args.num_envs_sweep:
            say(f"byot: 1 Atari game, {num_envs} envs")
            over = [o for o in size["atari_overrides"] if not o.startswith("envs.num_envs=")]
            res["byot"]["atari_num_envs"][str(num_envs)] = run_case("byot", dict(
                config="configs/atari40.yaml", games=[ATARI_GAMES[0]], iterations=iters,
                overrides=over + [f"envs.num_envs={num_envs}"] + eval_off + dev))
        for n in args.minatar_games:
            say(f"byot: {n} MinAtar game(s)")
            res["byot"]["minatar"][str(n)] = run_case("byot", dict(
                config="configs/minatar5.yaml", games=list(MINATAR_GAMES[:n]), iterations=iters,
                overrides=size["minatar_overrides"] + eval_off + dev))
            for name, v in variants(args).items():
                say(f"byot: {n} MinAtar game(s), {name}")
                res["byot"].setdefault(f"minatar_{name}", {})[str(n)] = run_case("byot", dict(
                    config="configs/minatar5.yaml", games=list(MINATAR_GAMES[:n]), iterations=iters,
                    overrides=size["minatar_overrides"] + eval_off + dev + variant_overrides(v)))
    if args.interleave:
        res["interleaved"] = []
        for k in range(args.interleave):
            order = interleave_order(k, args.interleave_teacher)
            pair = {"order": order}
            for side in order:
                say(f"interleaved pair {k + 1}/{args.interleave}: {side}")
                if side.startswith("teacher"):
                    pair[side] = run_case("teacher", dict(
                        base, threads=n_cores, updates=size["cleanrl_updates"], in_ray=side == "teacher_in_ray",
                        overrides=[o for o in size["atari_overrides"] if not o.startswith("finetune.updates=")]
                        + [f"model.precision={args.precision}"]))
                elif side == "cleanrl":
                    pair["cleanrl"] = cleanrl_ours()
                else:
                    pair["byot"] = byot_atari(1, [])
            res["interleaved"].append(pair)
    res["ratios"] = ratios(res)
    return res


def interleave_order(k: int, teacher: bool = False) -> list[str]:
    """Pair k's sides in the order they run, reversed every other pair (ABBA ABBA ...), so
    a linear drift cancels; ``teacher``: the Teacher class alone, plain and in Ray, too."""
    sides = ["cleanrl", "teacher_plain", "teacher_in_ray", "byot"] if teacher else ["cleanrl", "byot"]
    return sides if k % 2 == 0 else sides[::-1]


def interleaved_ratios(pairs: list[dict]) -> dict:
    """Per pair byot's iteration and fine-tuning steps/s over the CleanRL loop's, and their
    medians: the headline ratio with both sides measured minutes apart."""
    it = [p["byot"]["iteration_env_steps_per_s"] / p["cleanrl"]["env_steps_per_s"] for p in pairs]
    ft = [p["byot"]["finetune_env_steps_per_s"] / p["cleanrl"]["env_steps_per_s"] for p in pairs]
    out = {"byot_vs_cleanrl": statistics.median(it), "byot_finetune_vs_cleanrl": statistics.median(ft),
           "per_pair_byot_vs_cleanrl": it, "per_pair_byot_finetune_vs_cleanrl": ft, "pairs": len(pairs)}
    for side in ("teacher_plain", "teacher_in_ray"):
        if all(side in p for p in pairs):
            r = [p[side]["env_steps_per_s"] / p["cleanrl"]["env_steps_per_s"] for p in pairs]
            out[f"{side}_vs_cleanrl"], out[f"per_pair_{side}_vs_cleanrl"] = statistics.median(r), r
    return out


VARIANT_PARTS = {"bf16": ("precision", "bf16"), "fused": ("fused_adam", True), "compile": ("compile", True)}


def parse_variant(name: str) -> dict:
    """``bf16_fused_compile`` -> {"precision": "bf16", "fused_adam": True, "compile": True}."""
    out = {"precision": "fp32", "fused_adam": False, "compile": False}
    parts = name.split("_")
    for part in parts:
        if part not in VARIANT_PARTS or parts.count(part) > 1:
            raise ValueError(f"--variants: {name!r} is not '_'-joined distinct parts of {', '.join(VARIANT_PARTS)}")
        key, value = VARIANT_PARTS[part]
        out[key] = value
    return out


def variants(args: argparse.Namespace) -> dict[str, dict]:
    """The learner variants measured beside the defaults: name -> the settings it changes."""
    names = (["bf16"] if args.bf16 else []) + [n for n in args.variants if n != "bf16" or not args.bf16]
    return {n: parse_variant(n) for n in names}


def variant_overrides(v: dict) -> list[str]:
    return [f"model.precision={v['precision']}", f"model.fused_adam={str(v['fused_adam']).lower()}",
            f"model.compile={str(v['compile']).lower()}"]


def measured_variants(byot: dict) -> list[str]:
    """The learner variants with a 1-game Atari result (``atari_<name>``; not the other
    1-game cases kept under ``atari_``)."""
    return [k[len("atari_"):] for k in byot if k.startswith("atari_") and "1" in byot[k]
            and k[len("atari_"):] not in ("eval_on", "num_envs", "one_thread")]


def _ppo():
    from byot_ray.config import load_config

    return load_config(ROOT / "configs/atari40.yaml").ppo


def ratios(res: dict) -> dict:
    out: dict = {}
    byot = res.get("byot", {}).get("atari", {})
    peer = res.get("cleanrl", {})
    if byot and peer:
        vs = {}
        for n, r in byot.items():
            denom = peer["ours"]["env_steps_per_s"] if n == "1" else \
                peer.get("side_by_side", {}).get(n, {}).get("aggregate_env_steps_per_s")
            if denom:
                vs[n] = r["iteration_env_steps_per_s"] / denom
        out["byot_vs_cleanrl"] = vs
        if "1" in byot:
            out["byot_finetune_vs_cleanrl"] = byot["1"]["finetune_env_steps_per_s"] / peer["ours"]["env_steps_per_s"]
            out["byot_vs_cleanrl_own_network"] = byot["1"]["iteration_env_steps_per_s"] / peer["cleanrl"]["env_steps_per_s"]
    mb, mp = res.get("byot", {}).get("minatar", {}), peer.get("minatar", {})
    if mb and mp:  # MinAtar: byot's iteration (and fine-tuning phase) over N recipe loops with minatar_cnn
        out["minatar_byot_vs_cleanrl"] = {n: mb[n]["iteration_env_steps_per_s"] / mp[n]["aggregate_env_steps_per_s"]
                                          for n in mb if n in mp}
        out["minatar_byot_finetune_vs_cleanrl"] = {
            n: mb[n]["finetune_env_steps_per_s"] / mp[n]["aggregate_env_steps_per_s"] for n in mb if n in mp}
    if "1" in byot and res.get("rllib"):
        out["byot_vs_rllib"] = byot["1"]["iteration_env_steps_per_s"] / res["rllib"]["ours"]["env_steps_per_s"]
        if "catalog" in res["rllib"]:
            out["byot_vs_rllib_catalog_network"] = byot["1"]["iteration_env_steps_per_s"] / res["rllib"]["catalog"]["env_steps_per_s"]
    if "1" in byot and res.get("limit"):
        out["rollout_vs_limit"] = byot["1"]["rollout_env_steps_per_s_per_game"] / res["limit"]["env_inference"]["env_steps_per_s"]
    for name in measured_variants(res.get("byot", {})):  # each against the recipe as CleanRL
        # writes it (fp32, default Adam, eager), like for like (the recipe with the same
        # change), and byot's defaults
        it = res["byot"][f"atari_{name}"]["1"]["iteration_env_steps_per_s"]
        out[name] = {k: v for k, v in {
            "byot_vs_cleanrl": it / peer["ours"]["env_steps_per_s"] if peer.get("ours") else None,
            f"byot_vs_cleanrl_{name}": it / peer[f"ours_{name}"]["env_steps_per_s"] if peer.get(f"ours_{name}") else None,
            "byot_vs_rllib": it / res["rllib"]["ours"]["env_steps_per_s"] if res.get("rllib") else None,
            "byot_vs_byot_fp32": it / byot["1"]["iteration_env_steps_per_s"] if "1" in byot else None,
        }.items() if v is not None}
        mm, mv = res["byot"].get("minatar", {}), res["byot"].get(f"minatar_{name}", {})
        out[name]["minatar_byot_vs_byot_fp32"] = {
            n: mv[n]["iteration_env_steps_per_s"] / mm[n]["iteration_env_steps_per_s"] for n in mv if n in mm}
    if res.get("interleaved"):
        out["interleaved"] = interleaved_ratios(res["interleaved"])
    if "1" in byot:
        out["ray_layer_share"] = byot["1"]["ray_layer_share"]
        out["ray_layer_share_at_nf100"] = byot["1"]["ray_layer_share_at_nf100"]
        out["bytes_per_transition"] = byot["1"]["bytes_per_transition"]
    return out


# --------------------------------------------------------------------------- output


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    byot = res.get("byot", {})
    names = measured_variants(byot)
    fig, axes = plt.subplots(1, 4 if names else 3, figsize=(19 if names else 14, 4))
    for ax, suite in zip(axes[:2], ("atari", "minatar")):
        rows = sorted(byot.get(suite, {}).items(), key=lambda kv: int(kv[0]))
        if rows:
            n = [int(k) for k, _ in rows]
            ax.plot(n, [1e6 / r["iteration_env_steps_per_s"] / 60 for _, r in rows], "o-", label="byot_ray iteration")
            ax.plot(n, [1e6 / r["finetune_env_steps_per_s"] / 60 for _, r in rows], "s--", label="fine-tuning phase")
        peer_res = res.get("cleanrl", {})
        if suite == "atari":  # 1 loop with every thread, then N side by side
            peer = [("1", peer_res["ours"])] if peer_res.get("ours") else []
            peer += list(peer_res.get("side_by_side", {}).items())
        else:
            peer = list(peer_res.get("minatar", {}).items())
        peer = sorted((int(k), v.get("aggregate_env_steps_per_s", v.get("env_steps_per_s"))) for k, v in peer)
        if peer:
            ax.plot([k for k, _ in peer], [1e6 / v / 60 for _, v in peer], "^:", label="CleanRL loop(s), same cores")
        ax.set_xlabel("number of games")
        ax.set_ylabel("minutes per 1M env steps (all games)")
        ax.set_title(f"{suite}: cost against the number of games")
        if ax.get_lines():
            ax.legend(fontsize=8)
    sweep = dict(byot.get("atari_num_envs", {}))
    if "1" in byot.get("atari", {}):  # the 1-game run at the default num_envs is a point too
        sweep.setdefault(str(res["settings"]["num_envs"]), byot["atari"]["1"])
    rows = sorted(sweep.items(), key=lambda kv: int(kv[0]))
    if rows:
        axes[2].plot([int(k) for k, _ in rows], [r["iteration_env_steps_per_s"] for _, r in rows], "o-",
                     label="byot_ray iteration (1 Atari game)")
        axes[2].plot([int(k) for k, _ in rows], [r["finetune_env_steps_per_s"] for _, r in rows], "s--",
                     label="fine-tuning phase")
    axes[2].set_xlabel("envs.num_envs")
    axes[2].set_ylabel("env steps/s")
    axes[2].set_title("Atari: throughput against envs.num_envs")
    if axes[2].get_lines():
        axes[2].legend(fontsize=8)
    if names:  # each learner setting: byot's 1-game iteration beside the CleanRL loop changed alike
        ax, peer = axes[3], res.get("cleanrl", {})
        labels = ["defaults"] + names
        ours = [byot.get("atari", {}).get("1", {}).get("iteration_env_steps_per_s", 0.0)] + [
            byot[f"atari_{n}"]["1"]["iteration_env_steps_per_s"] for n in names]
        loop = [peer.get("ours", {}).get("env_steps_per_s", 0.0)] + [
            peer.get(f"ours_{n}", {}).get("env_steps_per_s", 0.0) for n in names]
        x = range(len(labels))
        ax.bar([i - 0.2 for i in x], ours, 0.4, label="byot_ray iteration (1 Atari game)")
        ax.bar([i + 0.2 for i in x], loop, 0.4, label="CleanRL loop, same change")
        ax.set_xticks(list(x), labels, rotation=20, ha="right", fontsize=8)
        ax.set_ylabel("env steps/s")
        ax.set_title("Atari: learner settings (--bf16 / --variants)")
        ax.legend(fontsize=8)
    s = res.get("settings", {})
    for ax in axes:  # a case this run left out says so, not an empty frame
        if not ax.get_lines() and not ax.patches:
            ax.set_axis_off()
            ax.text(0.5, 0.5, "not measured in this run", ha="center", va="center",
                    transform=ax.transAxes, color="gray")
    fig.suptitle(f"byot_ray throughput ({s.get('cores')} cores, {s.get('device')}; {res.get('machine', {}).get('cpu', '')})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="benchmarks/throughput.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--parts", nargs="*", default=list(PARTS), choices=PARTS,
                   help="(none: only --interleave)")
    p.add_argument("--device", default="cpu", help="torch device of learners and inference (cpu, cuda)")
    p.add_argument("--precision", default="fp32", choices=("fp32", "bf16"),
                   help="of every learner (byot's model.precision, the CleanRL loops' update autocast); "
                        "the variants keep their own")
    p.add_argument("--game", default="Breakout")
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--atari-updates", type=int, default=8, help="finetune.updates (N_F) of the byot Atari runs")
    p.add_argument("--atari-games", type=int, nargs="*", default=[1, 2, 4, 8],
                   help="(none: no Atari runs of the peer or of byot, e.g. for the MinAtar cases alone)")
    p.add_argument("--byot-atari-games", type=int, nargs="+",
                   help="byot's Atari game counts, if not those of --atari-games (the CleanRL loops')")
    p.add_argument("--minatar-games", type=int, nargs="*", default=[1, 2, 4, 5], help="(none: no MinAtar runs)")
    p.add_argument("--num-envs-sweep", type=int, nargs="*", default=[8, 16, 32],
                   help="envs.num_envs values for 1 Atari game (none: skip the sweep)")
    p.add_argument("--one-thread-baseline", action="store_true",
                   help="also 1 Atari game with runtime.torch_threads=1 (the teacher's plan on "
                        "2 cores before its threads followed the phase)")
    p.add_argument("--no-eval-on", dest="eval_on", action="store_false",
                   help="skip the 1-game run with overlapped evaluation")
    p.add_argument("--bf16", action="store_true",
                   help="also model.precision=bf16 (1 Atari game, the MinAtar games) and the CleanRL "
                        "loop with the same bf16 autocast, beside the fp32 figures")
    p.add_argument("--variants", nargs="*", default=[], metavar="NAME",
                   help="other learner settings, each '_'-joined parts of bf16, fused (fused Adam), "
                        "compile (torch.compile of the updates): e.g. fused fused_compile bf16_fused_compile")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--cleanrl-updates", type=int, default=None,
                   help="updates timed per CleanRL loop (default: --repeats); more where byot's "
                        "iterations are long (--atari-updates 100) and --repeats is small")
    p.add_argument("--interleave", type=int, default=0, metavar="K",
                   help="K pairs of the 1-game CleanRL loop and byot's 1-game Atari iteration, run "
                        "alternately (ABBA): ratios.interleaved, robust to a machine that drifts")
    p.add_argument("--interleave-teacher", action="store_true",
                   help="each pair also times byot_ray's Teacher class alone (--cleanrl-updates "
                        "updates), in a plain process and as a Ray actor: which layer costs what")
    p.add_argument("--tiny", action="store_true", help="every path at a check-it-runs size")
    p.add_argument("--out", default=str(RESULTS))
    p.add_argument("--plot", default=str(PLOT))
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--child", nargs=2, metavar=("CASE", "PARAMS"), help=argparse.SUPPRESS)
    p.add_argument("--child-loop", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    for name in args.variants:
        try:
            parse_variant(name)
        except ValueError as exc:
            p.error(str(exc))
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            p.error(f"--device {args.device}: torch sees no CUDA device here")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.child:
        case, params = args.child
        print("RESULT " + json.dumps(CASES[case](json.loads(params))), flush=True)
        return {}
    if args.child_loop:  # Children(keep=True): one [case, params] a line, until stdin closes
        import ray

        ray.init(num_cpus=cores(), include_dashboard=False, log_to_driver=False)  # joined by every case
        for line in sys.stdin:
            case, params = json.loads(line)
            print("RESULT " + json.dumps(CASES[case](params)), flush=True)
        return {}
    from byot_ray.files import write_json
    from byot_ray.hostinfo import machine_info

    start = time.time()
    res = measure(args)
    res["machine"] = machine_info()
    res["command"] = "python benchmarks/throughput.py " + " ".join(argv if argv is not None else sys.argv[1:])
    res["wall_s"] = round(time.time() - start, 1)
    write_json(args.out, res, indent=1)
    plot(res, Path(args.plot))
    if not args.quiet:
        print(json.dumps(res["ratios"], indent=1))
    return res


if __name__ == "__main__":
    main()
