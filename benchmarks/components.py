"""Component benchmarks on this machine; results merge into benchmarks/results/components.json.

    python benchmarks/components.py [--seconds 2]

Environment throughput, random actions, one process: MinAtar (every game, N=1 and
N=64) and EnvPool Atari (Breakout and Pong, N=8/32, 1/2 EnvPool threads). One "step" is
one env step (an Atari step is ``frame_skip`` emulator frames). PPO fine-tuner
throughput ("ppo"): rollout env steps/s and update samples/s for the MinAtar CNN and
the paper's main Atari model on one CPU thread. Each run replaces only its own sections.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

import numpy as np

from byot_ray.config import AtariSettings, MinAtarSettings
from byot_ray.envs import make_vec_env
from byot_ray.envs.suites import MINATAR_GAMES
from byot_ray.files import write_json
from byot_ray.hostinfo import machine_info

RESULTS = Path(__file__).resolve().parent / "results" / "components.json"


def _steps_per_s(env, seconds: float, seed: int = 0) -> tuple[float, int]:
    """Random-action env steps per second (all envs counted) over ~``seconds``."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.spec.num_actions, (256, env.num_envs))
    env.reset()
    for k in range(5):  # warm-up: first steps of EnvPool threads / caches
        env.step(actions[k])
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for k in range(8):
            env.step(actions[(calls + k) % 256])
        calls += 8
    return calls * env.num_envs / elapsed, calls


def bench_envs(seconds_per_case: float = 2.0) -> dict:
    """``{case: {"suite", "game", "num_envs", "num_threads", "steps_per_s", "calls"}}``."""
    cases = [("minatar", g, n, 1) for g in MINATAR_GAMES for n in (1, 64)]
    cases += [("atari", g, n, t) for g in ("Breakout", "Pong") for n in (8, 32) for t in (1, 2)]
    out = {}
    for suite, game, n, threads in cases:
        settings = AtariSettings() if suite == "atari" else MinAtarSettings()
        env = make_vec_env(game, n, settings, seed=0, num_threads=threads)
        sps, calls = _steps_per_s(env, seconds_per_case)
        env.close()
        name = f"{suite}/{game}/N{n}" + (f"/threads{threads}" if suite == "atari" else "")
        out[name] = {"suite": suite, "game": game, "num_envs": n, "num_threads": threads,
                     "steps_per_s": round(sps, 1), "calls": calls}
        print(f"{name:32s} {sps:12,.0f} steps/s", flush=True)
    return out


def bench_ppo(updates: int = 3, horizon: int = 128) -> dict:
    """PPO fine-tuner throughput on CPU, one torch thread: env steps/s while collecting
    rollouts (with inference) and samples/s of the update (epochs x batch / update time),
    for the MinAtar CNN and the paper's main Atari model."""
    import torch

    from byot_ray.config import FinetuneConfig, PPOConfig
    from byot_ray.learning.models import build_model, count_parameters
    from byot_ray.learning.ppo import PPOFineTuner

    torch.set_num_threads(1)
    cases = [("minatar", "breakout", MinAtarSettings(), "minatar_cnn", 64, horizon),
             ("atari", "Breakout", AtariSettings(), "nature_cnn", 8, horizon)]
    out = {}
    for suite, game, settings, kind, n, horizon in cases:
        env = make_vec_env(game, n, settings, seed=0)
        model = build_model(kind, env.spec.obs_shape, env.spec.num_actions)
        ppo = PPOConfig(horizon=horizon)
        tuner = PPOFineTuner(model, env, ppo, FinetuneConfig(updates=updates), game, 0)
        tuner.run(updates=1)  # warm-up
        m = tuner.run(updates=updates).metrics
        batch = n * horizon
        name = f"{suite}/{kind}"
        out[name] = {"game": game, "model": kind, "params": count_parameters(model), "num_envs": n,
                     "horizon": horizon, "epochs": ppo.epochs, "minibatches": ppo.minibatches,
                     "torch_threads": 1, "updates": updates,
                     "rollout_env_steps_per_s": round(updates * batch / m["rollout_s"], 1),
                     "update_samples_per_s": round(updates * batch * ppo.epochs / m["update_s"], 1),
                     "finetune_env_steps_per_s": round(updates * batch / m["finetune_s"], 1)}
        env.close()
        print(f"{name:32s} rollout {out[name]['rollout_env_steps_per_s']:10,.0f} steps/s   "
              f"update {out[name]['update_samples_per_s']:10,.0f} samples/s", flush=True)
    return out


def write_results(section: str, results: dict, path: Path = RESULTS) -> None:
    """Merge ``{section: results}`` (plus command/machine/date) into the JSON file."""
    data = json.loads(path.read_text()) if path.exists() else {}
    data[section] = results
    data.setdefault("commands", {})[section] = " ".join(["python"] + sys.argv)
    data.setdefault("machines", {})[section] = machine_info()
    data.setdefault("dates", {})[section] = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    write_json(path, data, indent=2)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timed seconds per case")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--only", choices=["envs", "ppo"], help="run one section")
    parser.add_argument("--updates", type=int, default=3, help="timed PPO updates per case")
    parser.add_argument("--horizon", type=int, default=128, help="rollout steps per env per PPO update")
    args = parser.parse_args(argv)
    if args.only in (None, "envs"):
        write_results("envs", bench_envs(args.seconds), args.out)
    if args.only in (None, "ppo"):
        write_results("ppo", bench_ppo(args.updates, args.horizon), args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
