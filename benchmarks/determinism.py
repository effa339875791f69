"""Determinism check: every ``algo`` gives bit-identical results for a seed, before and
after a change.

Each case is one ``python -m byot_ray.main`` run (the command a user types) in its own
folder under ``--work``. What is compared, exactly (floats as their repr):

* every evaluation score logged to MLflow (``eval/score/<game>`` at every step) and every
  teacher training return (``train/return/<game>``);
* the final results table (``results.csv``);
* a SHA-256 of the final checkpoint's network weights (the student; for ``ppo_experts``
  every expert's), so a change that moves weights but not the rounded scores is caught.

    python benchmarks/determinism.py --record benchmarks/results/determinism.json   # before
    python benchmarks/determinism.py --check benchmarks/results/determinism.json    # after
    python benchmarks/determinism.py --check FILE --suites smoke                    # ~5 min

Suites: ``smoke`` (configs/smoke.yaml, every algo, ~3 min on 2 cores), ``minatar5``
(configs/minatar5.yaml, 2 iterations, every algo, ~20 min) and ``default`` (BYOT on the
``make run`` config, ~11 min). ``offline_pd`` distils from the experts that the same
suite's ``ppo_experts`` case exported (live, ``expert_checkpoints``), so it runs after it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_info  # noqa: E402

ALGOS = ("byot", "centroid", "multitask_ppo", "pcgrad", "ppo_experts", "offline_pd")
SUITES = {  # name: (config, overrides, algos)
    "smoke": ("configs/smoke.yaml", (), ALGOS),
    "minatar5": ("configs/minatar5.yaml", ("max_iterations=2",), ALGOS),
    "default": ("configs/default.yaml", (), ("byot",)),  # `make run`
    # one smoke game: how the test suite checks the recording itself on a machine other than
    # the recording's, where only the code path, not the floats, can be compared
    "smoke1": ("configs/smoke.yaml", ("games=[breakout]",), ("byot",)),
}
HISTORY_PREFIXES = ("eval/score/", "train/return/")


def weights_digest(tensors: dict) -> str:
    """SHA-256 over the sorted names, dtypes, shapes and raw bytes of a state dict."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.view(-1).view(t.dtype).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def checkpoint_digests(path: Path) -> dict[str, str]:
    import torch

    state = torch.load(path, map_location="cpu", weights_only=True)
    out = {}
    if state.get("student"):
        out["student"] = weights_digest(state["student"])
    for game, e in sorted((state.get("experts") or {}).items()):
        out[f"expert/{game}"] = weights_digest(e["weights"])
    return out


def run_case(work: Path, suite: str, algo: str, extra: list[str]) -> dict:
    """One CLI run; returns what is compared."""
    config, overrides, _ = SUITES[suite]
    args = [sys.executable, "-m", "byot_ray.main", "--config", config, "--no-progress",
            f"algo={algo}", f"output_dir={work / suite / algo}", f"mlflow.tracking_uri=sqlite:///{work / 'mlflow.db'}",
            "checkpoint.resume=false", *overrides, *extra]
    t = time.perf_counter()
    proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{suite}/{algo} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return dict(case_result(work, suite, algo), wall_s=round(time.perf_counter() - t, 1))


def case_result(work: Path, suite: str, algo: str) -> dict:
    """What a finished case left in ``work``: its run folder and the MLflow store."""
    import mlflow
    import torch

    base = next(p for p in (work / suite / algo).iterdir() if p.is_dir())
    run_dir = base / (base / "CURRENT").read_text().strip()
    with open(run_dir / "results.csv") as f:
        results = [dict(r) for r in csv.DictReader(f)]
    run_id = torch.load(run_dir / "latest.pt", map_location="cpu", weights_only=True)["mlflow_run_id"]
    client = mlflow.tracking.MlflowClient(f"sqlite:///{work / 'mlflow.db'}")
    history = {}
    for key in sorted(client.get_run(run_id).data.metrics):
        if key.startswith(HISTORY_PREFIXES):
            history[key] = [[m.step, repr(m.value)] for m in
                            sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp))]
    return {"results": results, "history": history, "weights": checkpoint_digests(run_dir / "latest.pt"),
            "run_dir": str(run_dir)}


def run_suite(work: Path, suite: str, algos: list[str]) -> dict:
    out = {}
    for algo in [a for a in algos if a in SUITES[suite][2]]:
        extra = []
        if algo == "offline_pd":
            if "ppo_experts" not in out:
                raise SystemExit("offline_pd needs the same suite's ppo_experts case first")
            experts = Path(out["ppo_experts"]["run_dir"]) / "experts"
            games = sorted(p.name for p in experts.iterdir())
            extra = ["expert_checkpoints={" + ", ".join(f"{g}: {experts / g / 'latest.pt'}" for g in games) + "}"]
        print(f"[determinism] {suite}/{algo} ...", flush=True)
        out[algo] = run_case(work, suite, algo, extra)
        print(f"[determinism] {suite}/{algo}: {out[algo]['wall_s']} s, "
              + ", ".join(f"{r['game']}={float(r['eval_score']):.3f}" for r in out[algo]["results"]), flush=True)
    return out


def machine() -> dict:
    """What bit-identical floats depend on besides the code: the CPU and the numeric stack."""
    return machine_info(("torch", "numpy"))


NORMALISED = ("ens", "hns")  # from the stored references (data, not computation)


def _computed(case: dict, part: str):
    """What the code computed: the results table without its normalised columns, so an
    updated reference table (e.g. re-measured experts) does not read as a changed result."""
    if part != "results":
        return case[part]
    return [{k: v for k, v in row.items() if k not in NORMALISED} for row in case[part]]


def compare(recorded: dict, now: dict) -> list[str]:
    """Every difference, as readable lines (empty: identical)."""
    diffs = []
    for suite, cases in now.items():
        for algo, case in cases.items():
            ref = recorded.get(suite, {}).get(algo)
            if ref is None:
                diffs.append(f"{suite}/{algo}: not in the recording")
                continue
            for part in ("results", "history", "weights"):
                if _computed(ref, part) != _computed(case, part):
                    diffs.append(f"{suite}/{algo}: {part} differ:\n  recorded {json.dumps(ref[part])[:800]}"
                                 f"\n  now      {json.dumps(case[part])[:800]}")
    return diffs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--record", metavar="FILE", help="run and write the results to FILE")
    mode.add_argument("--check", metavar="FILE", help="run and compare with FILE; exit 1 on any difference")
    p.add_argument("--suites", nargs="+", default=list(SUITES), choices=list(SUITES))
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS))
    p.add_argument("--work", help="run folders and MLflow store (default: a new temporary folder)")
    a = p.parse_args(argv)
    work = Path(a.work or tempfile.mkdtemp(prefix="byot_determinism_"))
    work.mkdir(parents=True, exist_ok=True)
    algos = [x for x in ALGOS if x in a.algos]
    if "offline_pd" in algos and "ppo_experts" not in algos:
        algos.insert(algos.index("offline_pd"), "ppo_experts")
    now = {suite: run_suite(work, suite, algos) for suite in a.suites}
    if a.record:
        path = Path(a.record)
        old = json.loads(path.read_text()) if path.exists() else {}
        old.update(now)
        old["command"] = "python benchmarks/determinism.py " + " ".join(sys.argv[1:] if argv is None else argv)
        old["machine"] = machine()
        old["git_head"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                         text=True).stdout.strip()
        write_json(path, old, indent=1)
        print(f"[determinism] recorded {', '.join(a.suites)} in {path}")
        return 0
    recorded = json.loads(Path(a.check).read_text())
    if recorded.get("machine") and recorded["machine"] != machine():
        print(f"[determinism] note: recorded on {recorded['machine']}, now {machine()}: floats may differ "
              "with the CPU or the numeric stack")
    diffs = compare(recorded, now)
    for d in diffs:
        print(f"[determinism] DIFFERENT {d}")
    n = sum(len(c) for c in now.values())
    print(f"[determinism] {n - len({d.split(':')[0] for d in diffs})} of {n} cases identical to {a.check}")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
