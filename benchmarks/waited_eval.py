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
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "waited_eval.json"

from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_info  # noqa: E402


def abba(label: str, sides: tuple[str, str], play, pairs: int) -> tuple[dict, dict]:
    """``pairs`` ABBA pairs of the two ``sides``; ``play(side) -> comparable result``. Fails
    unless every reading of both sides gives the same result. Returns the timing summary
    (seconds per reading, medians, saved seconds, per-pair and median speed-up of the second
    side over the first) and the result."""
    seconds: dict[str, list[float]] = {side: [] for side in sides}
    results: dict[str, object] = {}
    for k in range(pairs):
        for side in (sides if k % 2 == 0 else sides[::-1]):
            t = time.perf_counter()
            got = play(side)
            seconds[side].append(time.perf_counter() - t)
            if results.setdefault(side, got) != got:
                raise SystemExit(f"{label}, {side}: two evaluations of the same policy differ")
            print(f"[waited_eval] {label}, pair {k + 1}, {side}: {seconds[side][-1]:.1f} s", flush=True)
    first, second = sides
    if results[first] != results[second]:
        raise SystemExit(f"{label}: the scores of {second} differ from those of {first}")
    med = {side: statistics.median(v) for side, v in seconds.items()}
    ratios = [a / b for a, b in zip(seconds[first], seconds[second])]
    return {"seconds": seconds, "median_s": med, "saved_s": med[first] - med[second],
            "speedup_per_pair": ratios, "speedup": statistics.median(ratios), "scores_identical": True}, results[second]


def measure(run_dir: Path, episode_counts: list[int], pairs: int, workers: int) -> dict:
    import torch

    from byot_ray.learning.evaluation import evaluate_games, run_policies

    torch.set_num_threads(1)  # as the run's evaluator on a small machine (and the benchmarks)
    cfg, games, policies = run_policies(run_dir)
    out = {}
    for episodes in episode_counts:
        n = {"one_after_another": 1, "at_once": workers}
        timing, played = abba(f"{episodes} episodes", tuple(n), pairs=pairs, play=lambda side: evaluate_games(
            cfg, games, policies, cfg.seed, episodes, workers=n[side]))
        out[str(episodes)] = {**timing, "per_game_score": {g: v["score"] for g, v in played.items()}}
    return {"run_dir": str(run_dir), "algo": cfg.algo, "games": games, "workers": workers,
            "env_steps_per_game": cfg.env_steps_per_game, "by_episodes": out}


def measure_in_ray(run_dir: Path, episode_counts: list[int], pairs: int, cpus: int) -> dict:
    """The same, the way a run plays it: the run's own actors (its plan on a local Ray of
    ``cpus`` CPUs), the ``Evaluator`` against every game on its per-game actor
    (``eval.spread``), through the loop's own ``evaluation_calls``."""
    import ray

    from byot_ray import algorithms
    from byot_ray.algorithms.loop import evaluation_calls
    from byot_ray.learning.evaluation import run_policies
    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.runtime.actors import Actors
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

        def play(episodes: int, side: str) -> dict:
            refs = evaluation_calls(actors, targets, games, side == "per_game_actors", episodes=episodes)
            return {g: (r["scores"], r["lengths"]) for part in ray.get(refs) for g, r in part.items()}

        out = {str(e): abba(f"in Ray, {e} episodes", ("evaluator", "per_game_actors"),
                            lambda side, e=e: play(e, side), pairs)[0] for e in episode_counts}
        return {"plan": plan.describe(), "by_episodes": out}
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> dict:
    from byot_ray.learning.evaluation import free_cores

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
    write_json(a.out, result, indent=1)
    for e, r in result["by_episodes"].items():
        print(f"[waited_eval] {e} episodes per game: one after another {r['median_s']['one_after_another']:.1f} s, "
              f"at once {r['median_s']['at_once']:.1f} s ({r['speedup']:.2f}x, scores identical)")
    for e, r in result.get("in_ray", {}).get("by_episodes", {}).items():
        print(f"[waited_eval] in Ray, {e} episodes per game: evaluator {r['median_s']['evaluator']:.1f} s, "
              f"per-game actors {r['median_s']['per_game_actors']:.1f} s ({r['speedup']:.2f}x, scores identical)")
    return result


if __name__ == "__main__":
    main()
