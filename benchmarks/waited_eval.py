"""What a final evaluation costs when nothing else runs: one game after another (as the
run's ``Evaluator`` and the benchmarks played it until now) against every game at once
(``eval.spread`` in a run, ``evaluate_games(workers=...)`` in the learning and offline
benchmarks). Writes benchmarks/results/waited_eval.json.

    python benchmarks/waited_eval.py RUN_DIR [--episodes 32 256] [--pairs 2] [--in-ray]

``RUN_DIR`` is a finished run folder (e.g. ``make run``'s, under ``runs/``); its final
policy is played by the run's evaluation protocol and seeds. For each episode count the
two ways alternate in ABBA pairs (this machine's speed drifts), each one a median
reading, and their scores must be equal to the last digit (else the script fails).
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "waited_eval.json"

from benchmarks.components import machine_info  # noqa: E402


def timed(cfg, games, policies, seed: int, episodes: int, workers: int) -> tuple[float, dict]:
    from byot_ray.evaluation import evaluate_games

    t = time.perf_counter()
    played = evaluate_games(cfg, games, policies, seed, episodes, workers=workers)
    return time.perf_counter() - t, played


def measure(run_dir: Path, episode_counts: list[int], pairs: int, workers: int) -> dict:
    import torch

    from byot_ray.evaluation import run_policies

    torch.set_num_threads(1)  # as the run's evaluator on a small machine (and the benchmarks)
    cfg, games, policies = run_policies(run_dir)
    out = {}
    for episodes in episode_counts:
        seconds: dict[str, list[float]] = {"one_after_another": [], "at_once": []}
        scores: dict[str, dict] = {}
        for k in range(pairs):
            order = [("one_after_another", 1), ("at_once", workers)]
            for name, w in (order if k % 2 == 0 else order[::-1]):
                s, played = timed(cfg, games, policies, cfg.seed, episodes, w)
                seconds[name].append(s)
                if scores.setdefault(name, played) != played:
                    raise SystemExit(f"{name}: two evaluations of the same policy differ")
                print(f"[waited_eval] {episodes} episodes, pair {k + 1}, {name}: {s:.1f} s", flush=True)
        if scores["one_after_another"] != scores["at_once"]:
            raise SystemExit(f"{episodes} episodes: the scores played at once differ from one after another")
        med = {n: statistics.median(v) for n, v in seconds.items()}
        ratios = [a / b for a, b in zip(seconds["one_after_another"], seconds["at_once"])]
        out[str(episodes)] = {
            "seconds": seconds, "median_s": med, "saved_s": med["one_after_another"] - med["at_once"],
            "speedup_per_pair": ratios, "speedup": statistics.median(ratios), "scores_identical": True,
            "per_game_score": {g: v["score"] for g, v in scores["at_once"].items()}}
    return {"run_dir": str(run_dir), "algo": cfg.algo, "games": games, "workers": workers,
            "env_steps_per_game": cfg.env_steps_per_game, "by_episodes": out}


def measure_in_ray(run_dir: Path, episode_counts: list[int], pairs: int, cpus: int) -> dict:
    """The same, the way a run plays it: the run's own actors (its plan on a local Ray of
    ``cpus`` CPUs), the ``Evaluator`` against every game on its per-game actor
    (``eval.spread``), through the loop's own ``evaluation_calls``."""
    import ray

    from byot_ray import algorithms
    from byot_ray.algorithms.loop import evaluation_calls
    from byot_ray.evaluation import run_policies
    from byot_ray.runtime.actors import Actors
    from byot_ray.runtime.common import ModelShape
    from byot_ray.runtime.connect import alive_nodes
    from byot_ray.runtime.planner import plan_resources, reserve_plan

    cfg, games, policies = run_policies(run_dir)
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    try:
        plan = plan_resources(alive_nodes(), len(games), cfg.runtime)
        pg, plan = reserve_plan(plan, cfg.runtime.placement_timeout_s, print)
        actors = Actors(cfg, games, ModelShape.for_games(cfg, games), plan, pg, tag="waited_eval",
                        algorithm=algorithms.get(cfg.algo))
        actors.wait_ready(300)
        shared = len({id(p) for p in policies.values()}) == 1
        targets = ([(ray.put(policies[games[0]].state_dict()), None)] if shared else
                   [(ray.put(policies[g].state_dict()), [g]) for g in games])
        out = {}
        for episodes in episode_counts:
            seconds: dict[str, list[float]] = {"evaluator": [], "per_game_actors": []}
            scores: dict[str, dict] = {}
            for k in range(pairs):
                order = [("evaluator", False), ("per_game_actors", True)]
                for name, spread in (order if k % 2 == 0 else order[::-1]):
                    t = time.perf_counter()
                    refs = evaluation_calls(actors, targets, games, spread, episodes=episodes)
                    played = {g: r for part in ray.get(refs) for g, r in part.items()}
                    seconds[name].append(time.perf_counter() - t)
                    got = {g: (r["scores"], r["lengths"]) for g, r in played.items()}
                    if scores.setdefault(name, got) != got:
                        raise SystemExit(f"{name}: two evaluations of the same policy differ")
                    print(f"[waited_eval] in Ray, {episodes} episodes, pair {k + 1}, {name}: "
                          f"{seconds[name][-1]:.1f} s", flush=True)
            if scores["evaluator"] != scores["per_game_actors"]:
                raise SystemExit(f"{episodes} episodes: the per-game actors' scores differ from the evaluator's")
            med = {n: statistics.median(v) for n, v in seconds.items()}
            ratios = [a / b for a, b in zip(seconds["evaluator"], seconds["per_game_actors"])]
            out[str(episodes)] = {"seconds": seconds, "median_s": med,
                                  "saved_s": med["evaluator"] - med["per_game_actors"],
                                  "speedup_per_pair": ratios, "speedup": statistics.median(ratios),
                                  "scores_identical": True}
        return {"plan": plan.describe(), "by_episodes": out}
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> dict:
    from byot_ray.evaluation import free_cores

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--episodes", type=int, nargs="+", default=[32, 256])
    p.add_argument("--pairs", type=int, default=2, help="ABBA pairs per episode count")
    p.add_argument("--workers", type=int, default=0, help="processes at once (0: this machine's cores)")
    p.add_argument("--in-ray", action="store_true",
                   help="also time the run's own actors: the Evaluator against the per-game actors")
    p.add_argument("--out", type=Path, default=RESULTS)
    a = p.parse_args(argv)
    if not (a.run_dir / "DONE").exists():
        p.error(f"{a.run_dir}: not a finished run folder (no DONE file)")
    if a.pairs < 1 or min(a.episodes) < 1 or a.workers < 0:
        p.error("--pairs and --episodes must be >= 1, --workers >= 0")
    result = measure(a.run_dir, a.episodes, a.pairs, a.workers or free_cores())
    if a.in_ray:
        result["in_ray"] = measure_in_ray(a.run_dir, a.episodes, a.pairs, a.workers or free_cores())
    result.update({"command": " ".join(["python", "benchmarks/waited_eval.py", *(argv or sys.argv[1:])]),
                   "machine": machine_info(),
                   "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds")})
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1) + "\n")
    for e, r in result["by_episodes"].items():
        print(f"[waited_eval] {e} episodes per game: one after another {r['median_s']['one_after_another']:.1f} s, "
              f"at once {r['median_s']['at_once']:.1f} s ({r['speedup']:.2f}x, scores identical)")
    for e, r in result.get("in_ray", {}).get("by_episodes", {}).items():
        print(f"[waited_eval] in Ray, {e} episodes per game: evaluator {r['median_s']['evaluator']:.1f} s, "
              f"per-game actors {r['median_s']['per_game_actors']:.1f} s ({r['speedup']:.2f}x, scores identical)")
    return result


if __name__ == "__main__":
    main()
