"""Runtime benchmark: shipping cost, the runtime's own overhead, and the two distiller
input paths. Writes benchmarks/results/runtime.json.

    python benchmarks/runtime.py                 # all three parts (~10 minutes on 2 cores)
    python benchmarks/runtime.py --part ship     # or: overhead, loaders
    python benchmarks/runtime.py --tiny --out /tmp/runtime.json   # a check that it runs (~1 min)

* ship: bytes per transition of real final batches (a Teacher actor on EnvPool Breakout with
  the paper's main model, 128 envs x 128 steps as in Table I/III; MinAtar breakout with
  the minatar5 config), in the object store (Arrow) and as compressed IPC.
* overhead: BYOT iterations of configs/minatar5.yaml through ``byot_ray.algorithms.loop.train``; the
  share of each iteration's wall time that is not env stepping, inference or gradient
  steps = 1 - (slowest teacher's rollout + update + relabel time + the distiller's
  gradient-step time) / iteration wall time.
* loaders: the Distiller's load time and samples/s for the same final batches through
  plain Arrow (``ray.get``) and through Ray Data (``from_arrow_refs`` + ``iter_batches``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "runtime.json"

from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_info  # noqa: E402


TINY = ["envs.num_envs=8", "ppo.horizon=16"]  # --tiny: every part at a check-it-runs size
SIZE: list[str] = []


def _teacher_tables(config: str, game: str, overrides: list[str], copies: int = 1):
    """Final-batch tables from the runtime's own Teacher actor (one fine-tuning update)."""
    import ray

    from byot_ray.config import load_config, to_dict
    from byot_ray.learning.model_setup import ModelShape, make_model
    from byot_ray.runtime.teacher import Teacher

    cfg = load_config(ROOT / config, [f"games=[{game}]", "finetune.updates=1", *overrides, *SIZE])
    shape = ModelShape.for_games(cfg, [game])
    actor = ray.remote(Teacher).options(num_cpus=1).remote(game, 0, to_dict(cfg), shape, 0, 2)
    student = make_model(cfg, shape).state_dict()
    out = []
    for _ in range(copies):
        m, t = actor.finetune.options(num_returns=2).remote(student)
        out.append((ray.get(m), t))
    ray.kill(actor)  # the tables are the driver's objects and outlive it; its CPU is wanted
    return cfg, out  # by the loaders' Ray Data tasks (with it held, they wait forever)


def part_ship() -> dict:
    import ray

    from byot_ray.batches.schema import layout_of, num_transitions
    from byot_ray.batches.wire import bytes_per_transition, serialize_table

    res = {}
    for name, config, game, extra in [
            ("atari", "configs/atari40.yaml", "Breakout", []),
            ("minatar", "configs/minatar5.yaml", "breakout", [])]:
        cfg, [(m, ref)] = _teacher_tables(config, game, extra)
        table = ray.get(ref)
        obs_shape = layout_of(table).obs_shape
        state_bytes = 1
        for d in obs_shape:
            state_bytes *= d
        entry = {"game": game, "num_envs": cfg.envs.num_envs, "horizon": cfg.ppo.horizon,
                 "transitions": num_transitions(table), "bytes_per_transition": round(bytes_per_transition(table), 1),
                 "naive_stacked_state_bytes": state_bytes, "encode_s": round(m["encode_s"], 3)}
        for codec in ("lz4", "zstd"):
            t = time.perf_counter()
            buf = serialize_table(table, compression=codec)
            entry[f"ipc_{codec}_bytes_per_transition"] = round(buf.size / num_transitions(table), 1)
            entry[f"ipc_{codec}_encode_s"] = round(time.perf_counter() - t, 3)
        res[name] = entry
        print(name, entry, flush=True)
    return res


def part_loaders(games: int = 5, repeats: int = 3) -> dict:
    import ray
    import torch

    from byot_ray.learning.model_setup import ModelShape
    from byot_ray.runtime.distiller import Distiller

    res = {}
    cases = [("minatar", "configs/minatar5.yaml", "breakout", []),
             ("atari", "configs/atari40.yaml", "Breakout", ["envs.num_envs=32"])]
    for name, config, game, extra in cases[:1] if SIZE else cases:  # --tiny: one case checks the code
        cfg, batches = _teacher_tables(config, game, extra, copies=games)
        refs = [t for _, t in batches]
        shape = ModelShape.for_games(cfg, [game])
        entry = {"game": game, "tables": len(refs), "transitions": sum(m["transitions"] for m, _ in batches)}
        for loader in ("arrow", "ray_data"):
            from byot_ray.config import to_dict
            d = to_dict(cfg)
            d["distill"]["loader"] = loader
            d["distill"]["steps"] = 2 if SIZE else 20
            actor = ray.remote(Distiller).options(num_cpus=1).remote(d, shape, 0, 2, "cpu")
            ray.get(actor.begin.remote())  # a new student, as a run's first iteration has
            runs = []
            for _ in range(repeats):
                _, mref = actor.distill.options(num_returns=2).remote(refs)
                runs.append(ray.get(mref))
            best = min(runs, key=lambda r: r["load_s"])
            entry[loader] = {"load_s": round(best["load_s"], 3),
                             "load_transitions_per_s": round(entry["transitions"] / best["load_s"], 1),
                             "step_samples_per_s": round(best["samples_per_s"], 1),
                             "end_to_end_samples_per_s": round(best["samples"] / (best["load_s"] + best["step_s"]), 1),
                             "load_s_all_runs": [round(r["load_s"], 3) for r in runs]}
            ray.kill(actor)
        res[name] = entry
        print(name, entry, flush=True)
        del refs, batches
        torch.cuda.empty_cache() if torch.cuda.is_available() else None
    return res


def part_overhead(iterations: int) -> dict:
    import mlflow

    from byot_ray.algorithms.loop import train
    from byot_ray.config import load_config

    tmp = Path(tempfile.mkdtemp(prefix="byot_overhead_"))
    cfg = load_config(ROOT / "configs/minatar5.yaml", [
        f"max_iterations={iterations}", f"output_dir={tmp / 'runs'}",
        f"mlflow.tracking_uri=sqlite:///{tmp / 'mlflow.db'}", "eval.every_iterations=1000", *SIZE,
        *(["games=[breakout, asterix]", "finetune.updates=2", "distill.steps=4", "eval.episodes=4",
                                        "mlflow.report=false"] if SIZE else [])])
    out = train(cfg, str(ROOT / "configs/minatar5.yaml"), progress=False)
    client = mlflow.tracking.MlflowClient(out["tracking_uri"])

    def hist(key):
        return [m.value for m in sorted(client.get_metric_history(out["mlflow_run_id"], key), key=lambda m: m.step)]

    wall, teach, dstep = hist("perf/iteration_s"), hist("perf/teacher_compute_s"), hist("perf/distill_step_s")
    measure, ship = hist("perf/distill_measure_s"), hist("perf/ship_s")
    shares = [1 - (t + d) / w for w, t, d in zip(wall, teach, dstep)]
    return {"config": "configs/minatar5.yaml", "iterations": iterations,
            "iteration_s": [round(x, 2) for x in wall],
            "teacher_compute_s": [round(x, 2) for x in teach],
            "distill_step_s": [round(x, 2) for x in dstep],
            "distill_kl_measure_s": [round(x, 2) for x in measure],
            "ship_s": [round(x, 3) for x in ship],
            "overhead_share": [round(x, 4) for x in shares],
            "overhead_share_mean": round(sum(shares) / len(shares), 4),
            "env_steps_per_s": [round(x, 1) for x in hist("perf/env_steps_per_s")]}


def main(argv: list[str] | None = None) -> dict:
    import ray

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--part", choices=["ship", "overhead", "loaders"], action="append")
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--tiny", action="store_true", help="8 envs x 16 steps everywhere: checks that it runs")
    p.add_argument("--out", type=Path, default=RESULTS)
    a = p.parse_args(argv)
    parts = a.part or ["ship", "loaders", "overhead"]
    SIZE[:] = TINY if a.tiny else []
    out_path = a.out
    data = json.loads(out_path.read_text()) if out_path.exists() else {}
    try:
        for part in sorted(parts, key=lambda p: p == "overhead"):  # ship and loaders share one Ray
            if part == "overhead":
                if ray.is_initialized() and not a.tiny:  # --tiny checks the code: it joins this one
                    ray.shutdown()  # the run starts its own, as `python -m byot_ray.main` does
                data["overhead"] = part_overhead(a.iterations)
            else:
                if not ray.is_initialized():
                    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
                data[part] = part_ship() if part == "ship" else part_loaders(*((2, 1) if a.tiny else ()))
            data.setdefault("commands", {})[part] = "python benchmarks/runtime.py " + " ".join(
                sys.argv[1:] if argv is None else argv)
            data.setdefault("machine", machine_info())
            write_json(out_path, data, indent=2)
    finally:
        if ray.is_initialized():
            ray.shutdown()
    print(f"wrote {out_path}")
    return data


if __name__ == "__main__":
    main()
