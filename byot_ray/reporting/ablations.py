"""The paper's ablations (Appendices E-G) read from a learning-benchmark summary: per design
conclusion, a variant's IQM normalised score minus the setting it ablates, with a
stratified-bootstrap 95% interval over seeds (``metrics.difference_ci``), the verdict by
``RULE``, and what the variant costs. ``benchmarks/learning_minatar.py`` trains the variants
(``configs/ablations/<factor>.yaml`` over BYOT's chosen setting) and writes these rows.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from byot_ray.reporting import analysis, metrics

#: The verdict's rule, fixed before any ablation ran.
RULE = ("a conclusion that a factor hurts agrees where the whole interval of variant minus setting is below 0; "
        "one that it is comparable agrees where the whole interval lies within +-MARGIN (10 points of the "
        "normalised IQM); an interval on the other side of 0 disagrees; anything else is not resolved at this "
        "many seeds. The reference divides the variant and the setting alike, so its own uncertainty scales "
        "the difference without moving it across 0 on any game; the interval resamples the runs only, so a row with "
        "one run of the variant or of the setting has no interval and is not resolved.")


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


def ablation_rows(summary: dict, base: str, parameters: dict[str, int], claims=CLAIMS,
                  reps: int = 2000, iteration_s: dict[str, float] | None = None) -> list[dict]:
    """Per claim whose variant and ``base`` both have runs: the two IQMs, the difference with
    its interval, the verdict, and the costs against ``base`` (``parameters``: each method's
    parameter count; ``iteration_s``: each method's seconds per iteration timed side by side
    in one run, else the mean over the units' own iterations, which ran at different times)."""
    rows = []
    if base not in summary["methods"]:
        return rows
    b, norm = normalised_runs(summary, base)
    timed = iteration_s or {}

    def seconds(m: str) -> tuple[float | None, float | None, str]:
        """The variant's and the setting's seconds per iteration, and where they come from."""
        if base in timed and m in timed:
            return timed[m], timed[base], "timed side by side"
        return summary["methods"][m]["mean_iteration_s"], summary["methods"][base]["mean_iteration_s"], "the units' mean"

    b_params = parameters[base]
    b_iqm = metrics.stratified_bootstrap_ci(b, "iqm", reps=reps, seed=0)  # one interval for the setting, every row
    for i, c in enumerate(claims):
        if c.method not in summary["methods"]:
            continue
        v, _ = normalised_runs(summary, c.method)
        point, lo, hi = metrics.difference_ci(v, b, "iqm", reps=reps, seed=i)
        iqm = {c.method: metrics.stratified_bootstrap_ci(v, "iqm", reps=reps, seed=i), base: b_iqm}
        params, (it, b_iter, source) = parameters[c.method], seconds(c.method)
        rows.append({
            "claim": c.name, "paper": c.paper, "expect": c.expect, "variant": c.method, "base": base,
            "normalised_by": norm, "seeds": {c.method: len(v), base: len(b)},
            "iqm": {m: {"point": p, "ci": [l_, h_]} for m, (p, l_, h_) in iqm.items()},
            "difference": {"point": point, "ci": [lo, hi]},
            "verdict": (verdict(c.expect, lo, hi) if min(len(v), len(b)) > 1
                        else "not resolved (one run: no interval over runs)"),
            "parameters": {c.method: params, base: b_params, "ratio": params / b_params},
            "iteration_s": {c.method: it, base: b_iter,
                            "ratio": it / b_iter if it is not None and b_iter else None, "source": source},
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
        table) + (f"\n\n({'/'.join(map(str, seeds))} test seeds per row; seconds per iteration: "
                  f"{' and '.join(sorted({r['iteration_s']['source'] for r in rows}))}.)\n" if rows else "")
