"""The paper's ablations (Appendices E-G) on MinAtar-5: do its four design conclusions hold?

Each ablation, ``configs/ablations/<factor>.yaml``, changes one factor of BYOT's setting chosen
on dev seeds (``learning_minatar.ABLATED``): a ResNet encoder, a decoder shared by policy and
critic, a one-hot game id, the teachers' parameter centroid in place of distillation. Every
variant and the setting itself train with ``benchmarks/learning_minatar.py`` (its cache,
snapshot and protocol: whole-game final scores, the fixed reference where it exists) on test
seeds, nothing being chosen by them. Then, per conclusion, the variant's IQM normalised score
minus the setting's, with a stratified-bootstrap 95% interval over seeds
(``byot_ray.reporting.metrics.difference_ci``), the verdict by the rule below, and what the
variant costs (parameters; seconds per iteration on the same machine)::

    python benchmarks/ablations_minatar.py                            # test seeds 100 101 102
    python benchmarks/ablations_minatar.py --from-cache --markdown     # the README's table

The verdict's rule, fixed before any ablation ran: a conclusion that a factor *hurts* agrees
where the whole interval is below 0; one that it is *comparable* agrees where the whole
interval lies within +-``MARGIN`` (10 points of the normalised IQM); an interval on the
other side of 0 disagrees; anything else is "not resolved" at this many seeds. The reference
divides the variant and the setting alike, so its own uncertainty scales the difference
without moving it across 0 on any game; the interval resamples the runs only.

Outputs: ``--out`` (learning_minatar's JSON of these methods with ``ablations`` added),
``--plot`` (its bars) and, with ``--report DIR``, ``python -m byot_ray.report``'s figures of
the runs (aggregates with intervals per variant, learning curves: the paper's Figures 7/8).
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.files import write_json  # noqa: E402
from byot_ray.reporting import analysis, metrics  # noqa: E402
from byot_ray.seeding import TEST_SEEDS  # noqa: E402


def _learning():
    """benchmarks/learning_minatar.py, the benchmark these runs are units of."""
    if str(ROOT / "benchmarks") not in sys.path:
        sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning_minatar

    return learning_minatar


class Claim(NamedTuple):
    """One of the paper's design conclusions and the ablation that tests it."""
    name: str
    method: str  # the variant (learning_minatar's ablation_<factor>)
    expect: str  # "worse" | "comparable": what the paper concludes of the variant
    paper: str  # the conclusion, as the paper words it, and where


CLAIMS = (
    Claim("resnet", "ablation_resnet", "comparable",
          "A ResNet encoder (10.9M parameters) \"achieves comparable results\" to the CNN (Appendix E)"),
    Claim("shared_decoder", "ablation_shared_decoder", "worse",
          "Sharing the decoder's fully connected layers between policy and critic (4.1M) "
          "\"drastically reduces performance\" (Appendix E)"),
    Claim("one_hot", "ablation_one_hot", "comparable",
          "A one-hot game encoding \"does not significantly impact online BYOT\" (Appendix F)"),
    Claim("centroid", "ablation_centroid", "worse",
          "The centroid of the teachers' parameters reaches 8.0% IQM HNS against BYOT's 105.9% (Appendix G)"),
)
#: How far apart "comparable" may be: the whole interval within +-MARGIN of the normalised IQM.
MARGIN = 0.10


def verdict(expect: str, lo: float, hi: float, margin: float = MARGIN) -> str:
    """The rule of the module docstring, on the interval [lo, hi] of variant minus setting."""
    if expect not in ("worse", "comparable"):
        raise ValueError(f"expect must be 'worse' or 'comparable', not {expect!r}")
    if expect == "worse":
        if hi < 0:
            return "agrees"
        return "does not agree (the variant is better)" if lo > 0 else "not resolved (the interval spans 0)"
    if -margin <= lo and hi <= margin:
        return "agrees"
    if hi < 0:
        return "does not agree (the variant is worse)"
    if lo > 0:
        return "does not agree (the variant is better)"
    return f"not resolved (the interval reaches past +-{margin:.2f})"


def normalised_runs(summary: dict, method: str) -> tuple[np.ndarray, str]:
    """[seeds, games] final scores of ``method`` normalised by the summary's primary reference
    (the fixed reference where it exists, else the same-budget experts), and its name."""
    games, random = summary["games"], summary["random_scores"]
    fixed = summary.get("fixed_reference")
    ref, name = ((fixed["scores"], "fixed reference") if fixed else (summary["expert_scores"], "same-budget experts"))
    per_seed = summary["methods"][method]["per_seed"]
    return (np.array([[(s["per_game"][g] - random[g]) / (ref[g] - random[g]) for g in games]
                      for s in per_seed.values()]), name)


def parameters(config: Path, method: str) -> int:
    """The parameter count of ``method``'s network on ``config``'s games (shapes only)."""
    import torch

    from byot_ray.config import load_config
    from byot_ray.envs.suites import resolve_games
    from byot_ray.learning.model_setup import ModelShape, make_model
    from byot_ray.learning.models import count_parameters

    cfg = load_config(config, overlays=list(_learning().METHOD_SPECS[method].overlays))
    shape = ModelShape.for_games(cfg, resolve_games(cfg.suite, cfg.games))
    with torch.device("meta"):
        return count_parameters(make_model(cfg, shape))


def ablation_rows(summary: dict, base: str, config: Path, claims=CLAIMS, reps: int = 2000) -> list[dict]:
    """Per claim whose variant and ``base`` both have runs: the two IQMs, the difference with
    its interval, the verdict, and the costs against ``base``."""
    rows = []
    if base not in summary["methods"]:
        return rows
    b, norm = normalised_runs(summary, base)
    b_params, b_iter = parameters(config, base), summary["methods"][base]["mean_iteration_s"]
    b_iqm = metrics.stratified_bootstrap_ci(b, "iqm", reps=reps, seed=0)  # one interval for the setting, every row
    for i, c in enumerate(claims):
        if c.method not in summary["methods"]:
            continue
        v, _ = normalised_runs(summary, c.method)
        point, lo, hi = metrics.difference_ci(v, b, "iqm", reps=reps, seed=i)
        iqm = {c.method: metrics.stratified_bootstrap_ci(v, "iqm", reps=reps, seed=i), base: b_iqm}
        params, it = parameters(config, c.method), summary["methods"][c.method]["mean_iteration_s"]
        rows.append({
            "claim": c.name, "paper": c.paper, "expect": c.expect, "variant": c.method, "base": base,
            "normalised_by": norm, "seeds": {c.method: len(v), base: len(b)},
            "iqm": {m: {"point": p, "ci": [l_, h_]} for m, (p, l_, h_) in iqm.items()},
            "difference": {"point": point, "ci": [lo, hi]},
            "verdict": verdict(c.expect, lo, hi),
            "parameters": {c.method: params, base: b_params, "ratio": params / b_params},
            "iteration_s": {c.method: it, base: b_iter,
                            "ratio": it / b_iter if it is not None and b_iter else None},
        })
    return rows


def markdown(rows: list[dict]) -> str:
    """The README's point-by-point table."""
    def pct(x: float) -> str:
        return f"{100 * x:.1f}%"

    table = []
    for r in rows:
        v, b = r["iqm"][r["variant"]], r["iqm"][r["base"]]
        d = r["difference"]
        it = r["iteration_s"]["ratio"]
        table.append([r["paper"], f"{pct(v['point'])} [{pct(v['ci'][0])}, {pct(v['ci'][1])}] vs "
                                  f"{pct(b['point'])} [{pct(b['ci'][0])}, {pct(b['ci'][1])}]",
                      f"{100 * d['point']:+.1f} [{100 * d['ci'][0]:+.1f}, {100 * d['ci'][1]:+.1f}]", r["verdict"],
                      f"{r['parameters'][r['variant']]:,} ({r['parameters']['ratio']:.2f}x)",
                      "-" if it is None or not math.isfinite(it) else f"{it:.2f}x"])
    seeds = sorted({n for r in rows for n in r["seeds"].values()})
    norm = rows[0]["normalised_by"] if rows else ""
    return analysis.markdown_table(
        ["the paper's conclusion", f"variant vs setting, IQM ({norm}) [95% CI]",
         "difference, points [95% CI]", "on MinAtar-5", "parameters (x setting)", "s per iteration (x setting)"],
        table) + (f"\n({'/'.join(map(str, seeds))} test seeds per row.)\n" if rows else "")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="benchmarks/ablations_minatar.py", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(TEST_SEEDS[:3]),
                   help="test seeds (default the first three)")
    p.add_argument("--claims", nargs="+", default=[c.name for c in CLAIMS], choices=[c.name for c in CLAIMS])
    p.add_argument("--budget", type=int, default=983_040, help="env steps per game")
    p.add_argument("--out", default="benchmarks/results/ablations_minatar.json")
    p.add_argument("--plot", default="benchmarks/results/ablations_minatar.png")
    p.add_argument("--report", metavar="DIR", help="also write python -m byot_ray.report's figures of the runs")
    p.add_argument("--markdown", action="store_true", help="print the README's point-by-point table")
    p.add_argument("--from-cache", action="store_true", help="train nothing: re-render from the cache")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--bench", nargs=argparse.REMAINDER, default=[],
                   help="the rest goes to benchmarks/learning_minatar.py as it is (e.g. --work DIR --config FILE)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse_args(argv)
    bench = _learning()
    claims = [c for c in CLAIMS if c.name in a.claims]
    methods = [bench.ABLATED, *(c.method for c in claims), "ppo_experts"]
    bargs = ["--methods", *methods, "--seeds", *map(str, a.seeds), "--budget", str(a.budget),
             "--out", a.out, "--plot", a.plot, "--write-snapshot",
             *(["--from-cache"] if a.from_cache else []), *(["--no-progress"] if a.no_progress else []),
             *(["--report", a.report] if a.report else []), *a.bench]
    data = bench.main(bargs)
    summary = data[data["reported"]]
    config = bench._config_path(bench.parse_args(bargs).config)
    data["ablations"] = {
        "command": "python benchmarks/ablations_minatar.py" + (" " + shlex.join(argv) if argv else ""),
        "rule": " ".join(__doc__.split("The verdict's rule, fixed before any ablation ran: ")[1]
                         .split("Outputs:")[0].split()),
        "margin": MARGIN, "base": bench.ABLATED, "seed_role": summary["seed_role"],
        "rows": ablation_rows(summary, bench.ABLATED, config, claims),
    }
    write_json(bench._path(a.out), data, indent=2)
    if a.markdown:
        print("\n" + markdown(data["ablations"]["rows"]))
    return data


if __name__ == "__main__":
    main()
