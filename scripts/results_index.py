"""The index of benchmarks/results/: docs/results/files.md, generated.

    .venv/bin/python scripts/results_index.py           # (re)write docs/results/files.md
    .venv/bin/python scripts/results_index.py --check   # exit 1 if the committed page is stale

Each row comes from the file itself: its ``command`` (or ``commands``), ``machine`` (or
``machines``) and ``date`` (or ``dates``); "not recorded" where a file has none. A figure
(PNG) takes them from the JSON of the same name. The status of every file is set in
``STATUS`` below (a file missing from it is an error, so a new result cannot go unindexed);
the pages that cite a file are found by searching README.md and docs/**/*.md for its path
(``{json,png}`` brace forms included).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.docs_pages import page_cli  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "results" / "files.md"

# current: holds a figure a results page leads with; supporting: the inputs and side studies a
# results page cites; superseded: replaced by a later measurement (in history/, or kept in place
# where a benchmark reads it), quoted only on the history page.
STATUS: dict[str, tuple[str, str]] = {
    "default_run.json": ("current", "make run: time, scores, ENS aggregates, where the time went"),
    "history/default_run_2026-12-21.json": ("superseded", "make run at 12 iterations on Atari's Table I PPO"),
    "history/default_run_2026-12-22.json": ("superseded", "make run on the tuned PPO with GAE lambda 0.95"),
    "history/default_run_983k_2026-12-22.json": ("superseded", "the same config at 983,040 steps per game (12 iterations)"),
    "learning_minatar.json": ("current", "learning benchmark at 983,040 steps per game: the test-seed table, its targets, the tuning ledger"),
    "learning_minatar.png": ("current", "the test-seed table's IQM and learning curves"),
    "history/learning_minatar_table_i_ppo_2026-12-21.json": (
        "superseded", "the dev-seed table of every method on Atari's Table I PPO (before the MinAtar PPO was tuned)"),
    "history/learning_minatar_table_i_ppo_2026-12-21.png": ("superseded", "its figure"),
    "learning_minatar.cache.json": ("supporting", "every finished (method, seed) unit of the learning benchmark"),
    "ablations_minatar.json": ("current", "the paper's ablations on MinAtar-5, test seeds: per conclusion, variant minus setting with its interval, verdict, costs"),
    "ablations_minatar.png": ("current", "each variant's IQM and its learning curves beside the setting's"),
    "ablations_minatar/settings.png": ("current", "the ablations' report: each variant's IQM with its interval, and during training (Figs 7/8)"),
    "ablations_minatar/aggregates.png": ("supporting", "the ablations' report: four aggregates per run and per variant"),
    "ablations_minatar/curves.png": ("supporting", "the ablations' report: per game, teachers' return and student's score during training"),
    "ablations_minatar/per_game.png": ("supporting", "the ablations' report: normalised score per game"),
    "ablations_minatar/profile.png": ("supporting", "the ablations' report: seconds per iteration by phase"),
    "ablations_minatar/performance_profile.png": ("supporting", "the ablations' report: performance profiles"),
    "ablations_iteration_s.json": ("current", "the ablations' cost column: one iteration of each variant and of the setting, timed side by side"),
    "learning_minatar.runs.json": ("supporting", "the MLflow runs of the learning benchmark's units, for reports on any machine"),
    "minatar_reference.cache.json": ("supporting", "the fixed reference's finished seeds (its table is written once every seed is done)"),
    "learning_minatar_327k_old_protocol.json": (
        "superseded", "327,680-step study under the earlier evaluation protocol (kept in place: the "
                      "learning benchmark's ledger reads it)"),
    "learning_minatar_327k_old_protocol.png": ("superseded", "its figure"),
    "offline_minatar.json": ("current", "offline PD headline: dataset students of the 1M experts, 2 experts' seeds pooled"),
    "offline_minatar.png": ("current", "recovery against dataset size (measured with the 983k experts)"),
    "offline_minatar_budget_study.json": ("current", "every offline recipe and budget in one table"),
    "offline_minatar_budget_study.png": ("current", "its figure"),
    "offline_minatar_983k_experts_seed0.json": ("supporting", "the dataset-size study (983,040-step experts, seed 0)"),
    "offline_minatar_983k_experts_seed0.png": ("supporting", "its figure"),
    "offline_minatar_tau0.1.json": ("supporting", "a sharpened distillation target (tau = 0.1): no gain"),
    "offline_minatar_tau0.1.png": ("supporting", "its figure"),
    "greedy_gap.json": ("supporting", "greedy against sampled play of the learning and 983k offline policies"),
    "greedy_gap_offline_1m.json": ("supporting", "greedy against sampled play of the 1M experts' dataset students"),
    "throughput_amd_interleaved_nf8.json": ("current", "1-game ratio to the CleanRL loop at N_F = 8, interleaved"),
    "throughput_amd_interleaved_nf100.json": ("current", "1-game ratio to the CleanRL loop at N_F = 100, interleaved"),
    "throughput_amd_interleaved_nf100.png": ("current", "its figure"),
    "throughput.json": ("current", "throughput: env limit, CleanRL recipe, RLlib, byot 1/2/4 Atari and 1/5 MinAtar games"),
    "throughput.png": ("current", "its figure"),
    "throughput_amd_8games.json": ("current", "8 Atari games and 2 / 4 MinAtar games"),
    "throughput_amd_8games.png": ("current", "its figure"),
    "throughput_minatar.json": ("current", "MinAtar-5 iteration against the CleanRL recipe with minatar_cnn (tuned PPO)"),
    "throughput_minatar.png": ("current", "its figure"),
    "throughput_bf16.json": ("current", "bf16 learners (model.precision=bf16)"),
    "throughput_bf16.png": ("current", "its figure"),
    "throughput_kernels.json": ("current", "fused Adam and torch.compile (model.fused_adam, model.compile)"),
    "throughput_kernels.png": ("current", "its figure"),
    "throughput_kernels_rllib.json": ("current", "the same opt-ins beside RLlib"),
    "throughput_kernels_rllib.png": ("current", "its figure"),
    "components.json": ("current", "env, PPO rollout and update speeds, one process"),
    "runtime.json": ("current", "bytes shipped per transition, loaders, the Ray layer's share of an iteration"),
    "waited_eval.json": ("current", "the waited-for evaluation: Evaluator against per-game actors"),
    "determinism.json": ("current", "the determinism recording (the smoke suite, every algo)"),
    "history/offline_minatar_983k_experts_seed1.json": ("superseded", "offline PD with the 983k seed-1 experts"),
    "history/offline_minatar_983k_experts_seed1.png": ("superseded", "its figure"),
    "history/offline_minatar_983k_pooled.json": ("superseded", "the 983k experts' seeds pooled (the earlier headline)"),
    "history/throughput_amd_nf8.json": ("superseded", "1-game ratio at N_F = 8, one side after the other"),
    "history/throughput_amd_nf100.json": ("superseded", "1-game ratio at N_F = 100, one side after the other"),
    "history/throughput_amd_nf8_worker_nice0.json": ("superseded", "the same at Ray worker niceness 0 (unusable ratio)"),
    "history/waited_eval_first.json": ("superseded", "first reading of the waited-for evaluation, in Ray"),
    "history/waited_eval_first_inprocess.json": ("superseded", "first reading, in-process workers"),
}
# the per-experts'-seed and pooled inputs of the offline study, by name
PATTERNS: list[tuple[str, str, str]] = [
    (r"offline_minatar_1m_experts_seed(\d)(.*)\.json", "supporting",
     "offline PD, the 1M experts' seed {0}{1}"),
    (r"offline_minatar_1m_experts_seed(\d)(.*)\.png", "supporting", "its figure"),
    (r"offline_minatar_1m(.*)_pooled\.json", "supporting", "offline PD{0}, both experts' seeds pooled"),
]
RECIPES = {"": ", dataset students", "_read2x": ", dataset students reading 2x",
           "_sd0.5": ", half the envs played by the student (sd0.5)",
           "_sd0.5_read2x": ", sd0.5 distilling 2x", "_sd0.5_read4x": ", sd0.5 distilling 4x",
           "_sd0.5_read2x_anneal": ", sd0.5 2x with the student's lr annealed",
           "_read2x_asterix_only": ", a student of asterix alone reading 2x"}
ORDER = {"current": 0, "supporting": 1, "superseded": 2}


def status(name: str) -> tuple[str, str] | None:
    """(status, what) of a file: ``STATUS`` first, then ``PATTERNS``."""
    if name in STATUS:
        return STATUS[name]
    for pattern, st, what in PATTERNS:
        m = re.fullmatch(pattern, name)
        if m:
            groups = [RECIPES.get(g, g) if i == len(m.groups()) - 1 or pattern.endswith("pooled\\.json") else g
                      for i, g in enumerate(m.groups())]
            return st, what.format(*groups)
    return None


def result_files() -> list[str]:
    return sorted(str(p.relative_to(RESULTS)) for p in RESULTS.rglob("*")
                  if p.is_file() and p.suffix in (".json", ".png"))


def _expand(text: str) -> str:
    """Brace forms written in the docs, ``x.{json,png}`` -> ``x.json x.png``."""
    def one(m: re.Match) -> str:
        head, alts, tail = m.group(1), m.group(2).split(","), m.group(3)
        return " ".join(head + a + tail for a in alts)
    return re.sub(r"([\w./-]*)\{([\w.,-]+)\}([\w./-]*)", one, text)


def citing_pages(name: str) -> list[str]:
    """The pages (README.md, docs/**/*.md, this index excepted) that name the file's path."""
    want = re.compile(r"(?<![\w/.-])benchmarks/results/" + re.escape(name) + r"(?![\w-])")
    pages = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
    return [str(p.relative_to(ROOT)) for p in pages
            if p != PAGE and p.exists() and want.search(_expand(p.read_text()))]


def _flat(value) -> str:
    if value is None:
        return "not recorded"
    if isinstance(value, dict):
        return "; ".join(f"{k}: {_flat(v)}" for k, v in value.items())
    return str(value)


def _machine(value) -> str:
    if isinstance(value, dict) and "cpu" in value:
        return f"{value['cpu']}, {value.get('cores', '?')} cores".replace("Intel(R) Xeon(R) Processor", "Intel Xeon")
    if isinstance(value, dict):
        return "; ".join(f"{k}: {_machine(v)}" for k, v in value.items())
    return _flat(value).replace("Intel(R) Xeon(R) Processor", "Intel Xeon")


def metadata(name: str) -> dict[str, str]:
    path = RESULTS / name
    src = path if path.suffix == ".json" else path.with_suffix(".json")
    if not src.exists() and (report := _report_of(path)):
        return {"command": f"the report written with {report.name}", "machine": "as that JSON",
                "date": "as that JSON"}
    if not src.exists():
        return {"command": "not recorded", "machine": "not recorded", "date": "not recorded"}
    d = json.loads(src.read_text())
    out = {"command": _flat(d.get("command", d.get("commands"))),
           "machine": _machine(d.get("machine", d.get("machines"))),
           "date": _flat(d.get("date", d.get("dates")))}
    if name.endswith(".cache.json"):
        out["command"] = "written by the learning benchmark (--write-snapshot) as units finish"
    if src != path:
        out = {"command": f"the figure of {src.name}", "machine": "as its JSON", "date": "as its JSON"}
    return out


def _report_of(path: Path) -> Path | None:
    """The JSON a report folder's figure was written beside (``x/`` by ``--out x.json --report x``)."""
    if path.parent != RESULTS and path.parent.with_suffix(".json").exists():
        return path.parent.with_suffix(".json")
    return None


def _cell(text: str) -> str:
    text = text.replace("|", "\\|")
    text = re.sub(r"/root/|/work/main/", "", text)  # where a run's own paths were absolute
    return text


def render() -> str:
    files = result_files()
    missing = [f for f in files if status(f) is None]
    gone = [f for f in STATUS if f not in files]
    if missing or gone:
        raise SystemExit(f"scripts/results_index.py: STATUS lacks {missing}; names files that are gone: {gone}")
    lines = ["# Index of benchmarks/results/", "",
             "<!-- generated by scripts/results_index.py from each file's own fields; do not edit -->", "",
             "Every file in `benchmarks/results/`, with the command, machine and date it records "
             "(\"not recorded\" where it has none; a figure shares its JSON's), its status and the pages "
             "that cite it. **current**: holds a figure a results page leads with; **supporting**: an input "
             "or side study a results page cites; **superseded**: replaced by a later measurement, quoted "
             "only on the [history page](history.md) (in `benchmarks/results/history/`, except where a "
             "benchmark still reads the file in place).", ""]
    for st in ORDER:
        rows = [f for f in files if status(f)[0] == st]
        lines += [f"## {st.capitalize()} ({len(rows)} files)", "",
                  "| file | what | machine | date | cited by |", "|---|---|---|---|---|"]
        commands = []
        for f in rows:
            m = metadata(f)
            cites = ", ".join("`README.md`" if p == "README.md" else f"[{p[len('docs/'):]}](../{p[len('docs/'):]})"
                              for p in citing_pages(f))
            lines.append(f"| `{f}` | {_cell(status(f)[1])} | {_cell(m['machine'])} | "
                         f"{_cell(m['date'])} | {cites or '**nothing**'} |")
            if f.endswith(".json"):
                commands.append(f"* `{f}`: `{_cell(m['command'])}`")
        lines += ["", f"Their commands, as each file records it:", ""] + commands + [""]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    return page_cli("scripts/results_index.py", __doc__.splitlines()[0], render, PAGE, argv)


if __name__ == "__main__":
    sys.exit(main())
