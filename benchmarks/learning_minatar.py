"""Learning benchmark on MinAtar-5: BYOT against multi-task PPO, PCGrad, single-game PPO
experts and the parameter-centroid ablation, all at the same env-step budget per game.

Every (method, seed) is one ``byot_ray.algorithms.loop.train`` run of ``--config`` (default
configs/minatar5.yaml) with the method's overlay ``configs/methods/<method>.yaml`` laid over it
(the config ``python -m byot_ray.main --config <config> --overlay configs/methods/<method>.yaml`` runs),
one after the other. Scores are expert-normalised (ENS) against
the single-game experts *of the same benchmark* (mean over seeds of ``ppo_experts``'
final per-game evaluation score; 0 = the stored uniform-random reference), aggregated
over games and seeds as IQM / median / mean / capped mean with stratified-bootstrap 95%
confidence intervals (rliable conventions, ``byot_ray.reporting.metrics``). The scores are each
unit's final policy played for ``--final-episodes`` (the paper's 256) whole games per game
after training, by the runs' own evaluation protocol and seeds (their 64-game evaluations
during training are the first games of it; a 64-game final score is too noisy to compare
methods by: the same students scored 91.9% and 99.0% IQM ENS at 64 and 256 games).

    python benchmarks/learning_minatar.py --methods byot_nd300 byot multitask_ppo pcgrad ppo_experts
    python benchmarks/learning_minatar.py --methods ppo_experts --seeds 0 --budget 327680 --set ppo.clip=0.2 \
        --work ~/.cache/byot_ray/ppo_screen/clip02                # a screen, in its own folder
    python benchmarks/learning_minatar.py --seeds 100 101 102 103 104 --methods byot ppo_experts ...
    python benchmarks/learning_minatar.py --from-cache --import ~/.cache/byot_ray/ppo_screen/*/partial.json

Choose on dev seeds, report on test seeds (``byot_ray.seeding``): ``--seeds`` is a list;
dev seeds 0-2 are for choosing settings, test seeds 100-104 for the reported table, and only
``TEST_METHODS`` (the fixed rows and each family's choice) may run on test seeds. The JSON
has the test table and the dev table (labelled), each from its own seeds only, and the
``ledger``: every setting tried on dev seeds (every unit of every setting stays in the cache,
keyed by its effective config), with its budget, seeds and dev score. Where the fixed
reference table exists (``benchmarks/minatar_reference.py``), every method also gets its
scores normalised by it, with intervals that carry the reference's own uncertainty: the
primary reading; the same-budget experts' ENS below is the second. The tuning's own steps
print and exit: ``--best-screens 2`` the screens to confirm on every dev seed
(benchmarks/plans/minatar_confirm.sh), ``--choose`` each family's setting for the test seeds.

The default budget is 983,040 steps/game (12 minatar5 iterations, ~1M: where single-game
experts are meaningful); one (method, seed) takes ~10 min on 2 cores, so 3 seeds of
every method is a multi-session job:

* each finished (method, seed) is stored in ``<work>/partial.json``, ``--work`` defaulting to
  ``~/.cache/byot_ray/learning_minatar`` (outside the work tree), and skipped on a re-run
  with the same settings; an interrupted run continues from its last checkpoint
  (``byot_ray`` resumes an unfinished run of the same name in ``<work>/runs``);
* ``--snapshot`` (default ``benchmarks/results/learning_minatar.cache.json``, committed)
  carries the finished units from one machine to the next: its entries are imported when
  the work cache lacks them, and ``--write-snapshot`` writes it after every finished unit.

Outputs: ``--out`` (JSON), ``--plot`` (PNG). Run folders and the MLflow store
(``sqlite:///<work>/mlflow.db``) stay under ``--work``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.config import ConfigError, flatten, read_overlay  # noqa: E402
from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_summary as machine  # noqa: E402
from byot_ray.reporting import analysis  # noqa: E402
from byot_ray.seeding import DEV_SEEDS, TEST_SEEDS  # noqa: E402
from byot_ray.seeding import seed_role as _any_seed_role  # noqa: E402

#: One overlay per method (``configs/methods/<method>.yaml``): its ``algo`` and the keys it
#: changes, each file saying why the variant is measured.
METHODS_DIR = ROOT / "configs" / "methods"


class Method(NamedTuple):
    """A benchmark method: its overlays (a byot_ray ``algo`` plus the keys they change, as the
    ledger lists them), and how it is drawn. An ablation is two overlays: the setting it
    ablates, then its one factor (``configs/ablations/<factor>.yaml``)."""
    algo: str
    overrides: tuple[str, ...]
    label: str
    color: str
    overlays: tuple[Path, ...]
    ablates: str | None = None


#: How each method is drawn and listed (in this order; an overlay not named here comes after,
#: drawn with its name and ``byot_ray.reporting.analysis.method_color``).
METHOD_STYLE = {
    "byot": ("BYOT (paper: N_D = 100 steps)", "tab:blue"),
    "byot_nd300": ("BYOT, N_D = 300 steps", "tab:brown"),
    "byot_epochs": ("BYOT, N_D = 100 passes", "tab:pink"),
    "byot_stop_kl": ("BYOT, KL < 0.002 (<= 1000 steps)", "tab:red"),
    "byot_keep_adam": ("BYOT, teacher Adam kept", "tab:cyan"),
    "byot_nd300_keep_adam": ("BYOT, N_D = 300, teacher Adam kept", "darkcyan"),
    "byot_stop_kl_keep_adam": ("BYOT, KL < 0.0005 (<= 1000 steps), teacher Adam kept", "crimson"),
    "byot_nf5": ("BYOT, N_F = 5", "tab:olive"),
    "byot_bf16": ("BYOT (paper), bf16 learners", "darkblue"),
    "byot_nd300_bf16": ("BYOT, N_D = 300, bf16 learners", "saddlebrown"),
    "multitask_ppo": ("multi-task PPO", "tab:orange"),
    "multitask_ppo_sum": ("multi-task PPO, sum clipped", "navajowhite"),
    "multitask_ppo_lr2e3": ("multi-task PPO, lr 2e-3", "darkorange"),
    "pcgrad": ("PCGrad", "tab:green"),
    "pcgrad_sum": ("PCGrad, sum clipped", "palegreen"),
    "pcgrad_lr2e3": ("PCGrad, lr 2e-3", "darkgreen"),
    "centroid": ("centroid (ablation)", "tab:purple"),
    "ppo_experts": ("PPO experts", "tab:gray"),
}
#: The ablations' colours, one each in their (sorted) order, none of them the setting's or the experts'.
ABLATION_COLORS = ("tab:brown", "tab:purple", "tab:cyan", "tab:olive", "tab:pink", "darkblue")


def _override_text(key: str, value) -> str:
    """``key=value`` as a command line would write it (YAML scalars: null, true, 0.0005)."""
    return f"{key}={value if isinstance(value, str) else json.dumps(value)}"


def load_methods(folder: Path = METHODS_DIR, ablations: Path | None = None,
                 ablated: str | None = None) -> dict[str, Method]:
    """Every method overlay in ``folder``, in ``METHOD_STYLE``'s order then by name; an overlay
    must name its ``algo`` (``byot_ray.config.read_overlay`` checks its keys). Then, with
    ``ablations`` and ``ablated``, one method ``ablation_<factor>`` per factor overlay there:
    the ``ablated`` method's overlay with the factor's laid over it, so each ablation changes
    only its own factor of that setting."""
    names = sorted(p.stem for p in folder.glob("*.yaml"))
    out = {}
    for name in [n for n in METHOD_STYLE if n in names] + [n for n in names if n not in METHOD_STYLE]:
        path = folder / f"{name}.yaml"
        data = read_overlay(path)
        algo = data.pop("algo", None)
        if not isinstance(algo, str):
            raise ConfigError(f"config overlay {str(path)!r}: a method names its algo (algo: byot, ...)")
        label, color = METHOD_STYLE.get(name, (name, analysis.method_color(name)))
        out[name] = Method(algo, tuple(_override_text(k, v) for k, v in flatten(data).items()), label, color, (path,))
    if ablations is None or not ablations.is_dir():
        return out
    if ablated not in out:
        raise ConfigError(f"the ablated method {ablated!r} has no overlay in {str(folder)!r}")
    base = out[ablated]
    for i, path in enumerate(sorted(ablations.glob("*.yaml"))):
        factor = read_overlay(path)
        algo = factor.pop("algo", base.algo)
        texts = [*base.overrides, *(_override_text(k, v) for k, v in flatten(factor).items()),
                 *((f"algo={algo}",) if algo != base.algo else ())]
        keys = dict(o.split("=", 1) for o in texts)  # the factor's own keys win (laid over last)
        name = f"ablation_{path.stem}"
        out[name] = Method(algo, tuple(f"{k}={v}" for k, v in keys.items()),
                           f"ablation: {path.stem.replace('_', ' ')} (of {ablated})", ABLATION_COLORS[i % len(ABLATION_COLORS)],
                           (*base.overlays, path), ablated)
    return out


#: The ablations (``configs/ablations/<factor>.yaml``, the paper's Appendices E-G) change one
#: factor of BYOT's setting chosen on dev seeds (``CHOSEN``). ``ablation_centroid`` is also
#: the paper's parameter-centroid row: the centroid distils nothing, so BYOT's distillation
#: settings change nothing in it, and it is run once, as the ablation.
ABLATED = "byot_stop_kl"
ABLATIONS_DIR = ROOT / "configs" / "ablations"
METHOD_SPECS = load_methods(ablations=ABLATIONS_DIR, ablated=ABLATED)
METHODS = tuple(METHOD_SPECS)

# Choose on dev seeds, report on test seeds (byot_ray.seeding's DEV_SEEDS and TEST_SEEDS).
# Every setting is tried and compared on DEV_SEEDS
# only (the tuning ledger in the JSON lists each one tried, with its budget, seeds and
# score); the reported table is on TEST_SEEDS, which nothing was chosen by, and only the
# methods below run there: the fixed rows, and each family's setting chosen on dev seeds.
FIXED_ROWS = {
    "byot": "fixed row: the paper's setting",
    "ppo_experts": "fixed row: the same-budget single-game experts",
}
#: Each family's setting as ``--choose`` prints it from the committed snapshot (the rule in
#: ``choose``), written as a method overlay in configs/methods/: a test holds the two equal,
#: and a family is added only once every one of its picks is confirmed on every dev seed.
CHOSEN = {
    "byot_stop_kl": "BYOT's choice on dev seeds 0-2 at 983,040 steps (--choose)",
    "multitask_ppo_lr2e3": "multi-task PPO's choice on dev seeds 0-2 at 983,040 steps (--choose)",
    "pcgrad_lr2e3": "PCGrad's choice on dev seeds 0-2 at 983,040 steps (--choose)",
}
TEST_METHODS = {**FIXED_ROWS, **CHOSEN}


#: Keys ``--set`` may give on test seeds: where a run runs and logs, not what it learns.
TEST_SEED_FREE_KEYS = ("runtime.", "mlflow.", "output_dir")


def seed_role(seed: int) -> str:
    """'dev' or 'test' (``byot_ray.seeding``'s roles); a reference seed is refused here."""
    r = _any_seed_role(seed)
    if r not in ("dev", "test"):
        raise ValueError(f"seed {seed} is a {r} seed, for benchmarks/minatar_reference.py only")
    return r


HISTORY_PREFIXES = ("eval/score/", "train/return/", "distill/kl/", "distill/kl_before/", "distill/agree/")
HISTORY_KEYS = ("perf/iteration_s", "distill/steps")
# 2: the whole-game evaluation protocol (version-1 results are not comparable); 3: keys carry
# the effective config's digest, so every setting tried stays in the cache (2 is re-keyed on load)
CACHE_VERSION = 3


# --------------------------------------------------------------------------- command line


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="benchmarks/learning_minatar.py",
                                description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=983_040,
                   help="env steps per game (rounded up to whole iterations); the default is 12 "
                        "minatar5 iterations (~10 min per method and seed on 2 cores)")
    p.add_argument("--seeds", type=int, nargs="+", default=list(DEV_SEEDS),
                   help=f"run seeds (a list). Dev seeds {list(DEV_SEEDS)} are for choosing settings; test "
                        f"seeds {list(TEST_SEEDS)} are for the reported table, and only the methods "
                        f"{list(TEST_METHODS)} (each family's choice) may run on them")
    p.add_argument("--methods", nargs="+", choices=METHODS,
                   help="default: on test seeds TEST_METHODS, else every method but the ablations "
                        f"(ablation_<factor>: the paper's, each with {ABLATED} and ppo_experts on test seeds; "
                        "--ablations-markdown)")
    p.add_argument("--config", default="configs/minatar5.yaml")
    p.add_argument("--eval-every", type=int, default=2, help="iterations between evaluations")
    p.add_argument("--eval-episodes", type=int, default=64, help="evaluation episodes per game")
    p.add_argument("--final-episodes", type=int, default=256,
                   help="play every finished unit's final policy for this many whole games per game, by "
                        "the same protocol and on the same seeds as the run's own evaluations (whose "
                        "--eval-episodes games are the first of them); the results use these scores. "
                        "256: the paper's (Appendix B); 0: the run's last evaluation")
    p.add_argument("--out", default="benchmarks/results/learning_minatar.json")
    p.add_argument("--work", default=str(Path.home() / ".cache" / "byot_ray" / "learning_minatar"),
                   help="run folders, MLflow store and partial.json (outside the work tree)")
    p.add_argument("--snapshot", default="benchmarks/results/learning_minatar.cache.json",
                   help="committed copy of the finished units: imported where the work cache lacks them")
    p.add_argument("--runs", default="benchmarks/results/learning_minatar.runs.json", metavar="PATH",
                   help="the finished units' MLflow runs as bundles (byot_ray.reporting.run_bundle), committed "
                        "beside the snapshot: --write-snapshot adds each unit's run, --report imports those "
                        "this machine's store lacks")
    p.add_argument("--export-runs", action="store_true",
                   help="add to --runs the MLflow run of every finished unit whose run is in this machine's "
                        "store and not yet there, and exit (trains nothing)")
    p.add_argument("--write-snapshot", action="store_true",
                   help="write --snapshot after every finished unit")
    p.add_argument("--reproduce", action="store_true",
                   help="train every finished unit of --methods x --seeds again (in <work>/reproduce) and check "
                        "that it reproduces the stored unit bit for bit: scores, final replay and every metric "
                        "history but timings. A match is recorded in the unit (with --write-snapshot, in the "
                        "snapshot, and the re-run's MLflow run joins --runs: a unit trained on a machine now "
                        "gone gets its run back); a difference stops, naming the fields, and keeps the stored "
                        "unit. Bit-identical needs the machine the unit trained on: same CPU model, packages")
    p.add_argument("--import", nargs="+", default=[], metavar="CACHE", dest="imports",
                   help="other caches (e.g. the partial.json of a screen run in its own --work) whose units "
                        "join this one's, and the snapshot's with --write-snapshot: every setting tried "
                        "reaches the ledger")
    p.add_argument("--plot", default="benchmarks/results/learning_minatar.png")
    p.add_argument("--from-cache", action="store_true",
                   help="train nothing: re-render the JSON and PNG from <work>/partial.json (after "
                        "playing the finals that lack their --final-episodes evaluation)")
    p.add_argument("--set", nargs="*", default=[], metavar="key=value", dest="extra",
                   help="extra config overrides for every run (e.g. runtime.num_cpus=2)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--report", metavar="DIR",
                   help="also write the report (python -m byot_ray.report) of the finished units' "
                        "MLflow runs into DIR, normalised as the JSON's primary reading: by the fixed "
                        "reference (--reference) where it exists, else by this benchmark's own ppo_experts "
                        "runs; a unit trained on another machine has its run imported from --runs' "
                        "bundles, and one without a bundle is left out)")
    p.add_argument("--reference", default="byot_ray/data/reference/minatar_ppo_reference.json",
                   help="the fixed reference table (benchmarks/minatar_reference.py): the primary normalised "
                        "score where it exists; the same-budget experts' ENS is the second reading")
    p.add_argument("--markdown", action="store_true",
                   help="also print the results as a markdown table (the README's), the training table and the targets")
    p.add_argument("--best-screens", type=int, metavar="K",
                   help="print each family's K best dev-seed screens at --budget on the tuned PPO, one "
                        "'METHOD [OVERRIDE ...]' line each (the confirmation plan's input), and exit: trains "
                        "and writes nothing")
    p.add_argument("--choose", action="store_true",
                   help="print each family's setting for the test seeds, one 'FAMILY METHOD [OVERRIDE ...]' "
                        f"line each: of its {CONFIRMED} best screens at {SCREEN_BUDGET:,} steps, the one whose "
                        "confirmation at --budget on every dev seed scores higher against the fixed reference; "
                        "trains and writes nothing")
    p.add_argument("--anchors-markdown", action="store_true",
                   help="also print our raw scores beside the published MinAtar anchors as a markdown table")
    p.add_argument("--ablations-markdown", action="store_true",
                   help="also print the point-by-point table of the paper's ablations (the README's), from "
                        "the ablation methods and ABLATED in --methods")
    p.add_argument("--time-iterations", type=int, metavar="ROUNDS",
                   help="time one training iteration of each of --methods side by side (seed: the first of "
                        "--seeds; ROUNDS rounds, the methods in order then reversed, each a fresh one-iteration "
                        "run in a temporary folder), write --timing and exit: the ablations' cost column "
                        "reads it. Trains no unit and scores nothing")
    p.add_argument("--timing", default="benchmarks/results/ablations_iteration_s.json", metavar="PATH",
                   help="the seconds per iteration --time-iterations writes and the ablations' costs read")
    p.add_argument("--ledger-markdown", action="store_true",
                   help="also print the ledger's rows at --budget on the tuned PPO (the dev-seed screens) as a "
                        "markdown table, best first within each family (docs/results/learning.md)")
    a = p.parse_args(argv)
    if a.budget <= 0 or a.eval_every <= 0 or a.eval_episodes <= 0:
        p.error("--budget, --eval-every and --eval-episodes must be > 0")
    a.seeds = list(dict.fromkeys(a.seeds))  # unique, in the given order
    for seed in a.seeds:
        try:
            seed_role(seed)
        except ValueError as exc:
            p.error(f"--seeds: {exc}")
    if a.best_screens is not None and a.best_screens <= 0:
        p.error("--best-screens must be > 0")
    if a.final_episodes < 0:
        p.error("--final-episodes must be >= 0 (0: the run's last evaluation)")
    if a.time_iterations is not None and a.time_iterations <= 0:
        p.error("--time-iterations must be > 0")
    if a.reproduce and a.from_cache:
        p.error("--reproduce trains the units again; --from-cache trains nothing")
    test_seeds = [s for s in a.seeds if seed_role(s) == "test"]
    if a.methods is None:
        a.methods = list(TEST_METHODS) if test_seeds else [m for m in METHODS if not METHOD_SPECS[m].ablates]
    a.methods = list(dict.fromkeys(a.methods))  # unique, in the given order
    if test_seeds:
        unchosen = [m for m in a.methods if m not in TEST_METHODS and METHOD_SPECS[m].ablates not in TEST_METHODS]
        if unchosen:
            p.error(f"--methods {unchosen} on test seeds {test_seeds}: "
                    f"test seeds are for the settings chosen on dev seeds only ({list(TEST_METHODS)}; "
                    "benchmarks/learning_minatar.py's TEST_METHODS says why each was chosen) and their "
                    "ablations (configs/ablations/)")
        learning = [o for o in a.extra if not o.split("=", 1)[0].startswith(TEST_SEED_FREE_KEYS)]
        if learning:
            p.error(f"--set {learning} on test seeds: a setting that runs on test seeds is a method overlay "
                    "in configs/methods/ named in TEST_METHODS, so nothing untried on dev seeds reaches them "
                    f"(only keys under {', '.join(TEST_SEED_FREE_KEYS)} may be set there)")
    return a


def _path(p: str) -> Path:
    """Relative paths are taken against the repository root (so the script runs from anywhere)."""
    path = Path(p)
    return path if path.is_absolute() else ROOT / path


def _config_path(p: str) -> Path:
    path = Path(p)
    return path if path.is_absolute() or path.exists() else ROOT / path


def _config_id(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path.resolve())


# --------------------------------------------------------------------------- the cache


def _key(method: str, seed: int) -> str:
    """A unit's name among the units of one setting."""
    return f"{method}/seed{seed}"


def digest(want: dict) -> str:
    """Short name of a unit's setting: its effective config's digest (``settings``)."""
    return want["config_digest"][:10]


def cache_key(method: str, seed: int, want: dict) -> str:
    """A unit's key in the cache: units of other settings (a screen, another budget) live
    beside it instead of replacing it."""
    return f"{_key(method, seed)}@{digest(want)}"


# The config texts units were run with before settings carried the effective config's digest
# (every one of them finished after its file's last change, by its finished_at): such a unit
# gets the digest now only while its file still has that text.
LEGACY_CONFIG_SHA1 = {"configs/minatar5.yaml": "10b1ff3e99c5", "configs/smoke.yaml": "27f0153f8da2"}


def _effective_digest(config: Path, budget: int, eval_every: int, eval_episodes: int, extra: list[str]) -> str:
    """The setting's digest (``byot_ray.config.setting_digest``) of the config every unit of it
    runs with: the file with the budget, the evaluation and the overrides."""
    from byot_ray.config import load_config, setting_digest

    return setting_digest(load_config(config, [f"env_steps_per_game={budget}", f"eval.every_iterations={eval_every}",
                                               f"eval.episodes={eval_episodes}", *extra]))


def _migrated(e: dict) -> dict:
    """An entry from before ``config_digest``: its digest from its config file, if that file
    still has the text the unit ran with; otherwise a digest that matches no setting today."""
    st = e["settings"]
    if "config_digest" in st:
        return e
    path = _config_path(st["config"])
    ran_with = st.get("config_sha1") or LEGACY_CONFIG_SHA1.get(st["config"])
    now = hashlib.sha1(path.read_bytes()).hexdigest()[:12] if path.exists() else None
    if ran_with is not None and ran_with == now:
        d = _effective_digest(path, st["budget"], st["eval_every"], st["eval_episodes"], st["extra"])
    else:
        d = f"text-{ran_with}"  # its config text is gone: listed in the ledger, matched by nothing
    e["settings"] = {**{k: v for k, v in st.items() if k != "config_sha1"}, "config_digest": d}
    return e


def load_cache(path: Path) -> dict:
    """The cache at ``path`` (empty if absent), every entry keyed by its setting. Version-2
    caches (one setting per method and seed, keyed ``method/seedN``) load too."""
    if path.exists():
        data = json.loads(path.read_text())
        if data.get("version") in (2, CACHE_VERSION):
            entries = (_migrated(e) for e in data["entries"].values())
            return {"version": CACHE_VERSION,
                    "entries": {cache_key(e["method"], e["seed"], e["settings"]): e for e in entries}}
        print(f"[learning_minatar] ignoring {path}: cache version {data.get('version')!r}", flush=True)
    return {"version": CACHE_VERSION, "entries": {}}


def same_setting(a: dict, b: dict) -> bool:
    return a.get("config_digest") == b.get("config_digest")


def with_settings(cache: dict, want: dict) -> dict:
    """{method/seedN: entry} of the units run with ``want``."""
    return {_key(e["method"], e["seed"]): check_method(e) for e in cache["entries"].values()
            if same_setting(e["settings"], want)}


def check_method(entry: dict) -> dict:
    """``entry``, if its method still means what it meant when the unit ran (its overlays'
    overrides, recorded since units carry them); a method whose overlays changed since is
    refused by name: a changed setting is a new method, under a new name."""
    ran, spec = entry.get("method_overrides"), METHOD_SPECS.get(entry["method"])
    if ran is not None and spec is not None and list(spec.overrides) != ran:
        raise SystemExit(f"method {entry['method']!r} ran seed {entry['seed']} as {ran}, and its overlays now say "
                         f"{list(spec.overrides)}: give the changed setting a new name")
    return entry


def save_cache(path: Path, cache: dict) -> None:
    write_json(path, cache, indent=1)  # atomic: an interrupt never leaves a half-written cache


def save_snapshot(path: Path, cache: dict) -> None:
    """The committed copy: every finished unit, of every setting (the ledger is made from it)."""
    old = load_cache(path)["entries"] if path.exists() else {}
    save_cache(path, {"version": CACHE_VERSION, "entries": {**old, **cache["entries"]}})


def save_run_bundle(path: Path, key: str, entry: dict) -> None:
    """Add the unit's MLflow run (its final replay logged) to the committed bundle file, so a
    report on another machine has it (``write_report`` imports it there)."""
    from byot_ray.reporting.run_bundle import export_run, read_bundles, write_bundles

    runs = read_bundles(path)
    runs[key] = export_run(entry["tracking_uri"], entry["mlflow_run_id"])
    write_bundles(path, runs)


def store_unit(args: argparse.Namespace, cache: dict, key: str, run: dict, cache_path: Path,
               snapshot: Path) -> None:
    """The cache after unit ``key`` finished (trained, or reproduced by ``run``); with
    ``--write-snapshot`` the snapshot too, and ``run``'s MLflow run as the unit's bundle."""
    save_cache(cache_path, cache)
    if args.write_snapshot:
        save_snapshot(snapshot, cache)
        save_run_bundle(_path(args.runs), key, run)


def export_runs(cache: dict, path: Path) -> list[str]:
    """``--export-runs``: the bundles of the units trained here that ``path`` lacks."""
    from byot_ray.reporting.run_bundle import export_run, has_run, read_bundles, write_bundles

    runs, added = read_bundles(path), []
    for key, e in sorted(cache["entries"].items()):
        if key in runs or not has_run(e["tracking_uri"], e["mlflow_run_id"]):  # not here: another machine's
            continue
        runs[key] = export_run(e["tracking_uri"], e["mlflow_run_id"])
        added.append(key)
    if added:
        write_bundles(path, runs)
    print(f"[learning_minatar] {len(added)} run(s) added to {path}: {', '.join(added) or 'none'}", flush=True)
    return added


def settings(args: argparse.Namespace) -> dict:
    """What makes a cached result reusable: the effective config (``config_digest``: the file
    with its bases and the code's defaults, the budget, the evaluation and the overrides), so a
    changed default (a re-tuned PPO) never passes for the old one, and the old value written as
    an override is the same setting as the new default."""
    path = _config_path(args.config)
    return {"budget": args.budget, "config": _config_id(path),
            "config_digest": _effective_digest(path, args.budget, args.eval_every, args.eval_episodes, args.extra),
            "eval_every": args.eval_every, "eval_episodes": args.eval_episodes, "extra": list(args.extra)}


# --------------------------------------------------------------------------- training


def run_name(method: str, seed: int, want: dict) -> str:
    """The unit's run folder and MLflow run name: one per setting, so a screen never resumes
    (or overwrites) the run of another setting."""
    return f"{method}-seed{seed}-{digest(want)}"


def overrides(args: argparse.Namespace, method: str, seed: int, work: Path, want: dict | None = None) -> list[str]:
    """The unit's overrides, laid over its config and its method's overlay (``method_config``)."""
    want = settings(args) if want is None else want
    return [f"seed={seed}", f"env_steps_per_game={args.budget}",
            f"eval.every_iterations={args.eval_every}", f"eval.episodes={args.eval_episodes}",
            f"output_dir={work / 'runs'}", f"mlflow.tracking_uri=sqlite:///{work / 'mlflow.db'}",
            "mlflow.experiment=learning_minatar", f"mlflow.run_name={run_name(method, seed, want)}",
            *args.extra]


def method_config(args: argparse.Namespace, method: str, seed: int, work: Path, want: dict | None = None):
    """The config a unit runs: ``--config``, the method's overlay, then the unit's overrides."""
    from byot_ray.config import load_config

    return load_config(_config_path(args.config), overrides(args, method, seed, work, want),
                       overlays=list(METHOD_SPECS[method].overlays))


def _resuming(run_root: Path) -> bool:
    """Whether byot_ray will resume an interrupted run in ``run_root`` (see open_run_dir)."""
    current = run_root / "CURRENT"
    if not current.exists():
        return False
    run_dir = run_root / current.read_text().strip()
    return run_dir.is_dir() and not (run_dir / "DONE").exists() and any(run_dir.glob("*.pt"))


def run_one(args: argparse.Namespace, method: str, seed: int, work: Path) -> dict:
    from byot_ray.algorithms import steps_per_iteration
    from byot_ray.algorithms.loop import train

    config = _config_path(args.config)
    want = settings(args)
    cfg = method_config(args, method, seed, work, want)
    per_iter = steps_per_iteration(cfg)  # a variant may change N_F
    resumed = _resuming(work / "runs" / run_name(method, seed, want))
    t0 = time.perf_counter()
    out = train(cfg, str(config), progress=not args.no_progress)
    wall = time.perf_counter() - t0
    # a resumed run may have logged a step twice (iterations after the last checkpoint are redone): the later wins
    hist = analysis.metric_histories(out["tracking_uri"], out["mlflow_run_id"], HISTORY_PREFIXES, HISTORY_KEYS)
    games = [r["game"] for r in out["rows"]]
    return {
        "method": method, "seed": seed, "settings": want, "games": games,
        "final": {r["game"]: r["eval_score"] for r in out["rows"]},
        "final_train_return": {r["game"]: r["train_return"] for r in out["rows"]},
        "method_overrides": list(METHOD_SPECS[method].overrides),  # what the name meant when it ran
        "iterations": out["iterations"], "env_steps_per_game": out["env_steps_per_game"],
        "steps_per_iteration": per_iter,
        "wall_s": round(wall, 2), "resumed": resumed,
        "sum_iteration_s": round(sum(v for _, v in hist.get("perf/iteration_s", [])), 2),
        "run_dir": out["run_dir"], "mlflow_run_id": out["mlflow_run_id"],
        "tracking_uri": out["tracking_uri"], "history": hist,
        "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
    }


#: What a re-run must reproduce bit for bit (``differences``); timings and where it ran may differ.
REPRODUCED = ("games", "final", "final_train_return", "iterations", "env_steps_per_game", "steps_per_iteration",
              "method_overrides", "final_eval", "history")
TIMING_HISTORIES = ("perf/iteration_s",)


def differences(stored: dict, rerun: dict) -> list[str]:
    """The fields of ``REPRODUCED`` that ``stored`` has and in which ``rerun`` differs from it
    (both as the cache holds them: JSON values), each named with the first value that differs;
    empty when the re-run reproduced the unit bit for bit."""
    def walk(a, b, where: str) -> list[str]:
        if isinstance(a, dict) and isinstance(b, dict):
            out = [f"{where}.{k}: only in the {'stored unit' if k in a else 're-run'}" for k in sorted(set(a) ^ set(b))]
            return out + [d for k in sorted(set(a) & set(b)) for d in walk(a[k], b[k], f"{where}.{k}")]
        if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            for i, (x, y) in enumerate(zip(a, b)):
                d = walk(x, y, f"{where}[{i}]")
                if d:
                    return d[:1]  # the first point of a history that differs says enough
            return []
        return [] if a == b and type(a) is type(b) else [f"{where}: stored {a!r}, re-run {b!r}"]

    def drop_timings(e: dict) -> dict:
        return {**e, "history": {k: v for k, v in e.get("history", {}).items() if k not in TIMING_HISTORIES}}

    a, b = drop_timings(stored), drop_timings(json.loads(json.dumps(rerun)))
    return [d for f in REPRODUCED if f in a for d in walk(a[f], b.get(f), f)]


def reproduce(args: argparse.Namespace, cache: dict, key: str, work: Path, cache_path: Path,
              snapshot: Path) -> dict:
    """``--reproduce`` of the stored unit ``key``: train it again in ``<work>/reproduce`` (its own
    run folders and MLflow store), play its final policy as the stored unit's was, and compare.
    On a match the unit records the re-run (``reproduced``) and, with ``--write-snapshot``, the
    snapshot does too and the re-run's MLflow run becomes the unit's bundle in ``--runs``; on a
    difference the re-run is written beside it and the run stops, the stored unit unchanged."""
    stored = cache["entries"][key]
    rerun = run_one(args, stored["method"], stored["seed"], work / "reproduce")
    episodes = stored.get("final_eval", {}).get("episodes", 0)
    if episodes:  # played as the stored unit was, so the replays compare
        play_final(rerun, episodes)
    diff = differences(stored, rerun)
    if diff:
        kept = write_json(work / "reproduce" / f"{stored['method']}-seed{stored['seed']}.json", rerun, indent=1)
        raise SystemExit(f"--reproduce: {key} (trained on {stored.get('machine', 'an unrecorded machine')}) did "
                         f"not reproduce on {rerun['machine']}; {len(diff)} difference(s), first: "
                         + "; ".join(diff[:5]) + f". The re-run is in {kept}; the stored unit is unchanged")
    stored.setdefault("reproduced", []).append(
        {k: rerun[k] for k in ("machine", "finished_at", "wall_s", "mlflow_run_id", "tracking_uri")})
    store_unit(args, cache, key, rerun, cache_path, snapshot)
    print(f"[learning_minatar] {key}: reproduced bit for bit on {rerun['machine']} ({rerun['wall_s']:.0f} s)",
          flush=True)
    return rerun


def time_iterations(args: argparse.Namespace, command: str) -> dict:
    """``--time-iterations``: seconds per training iteration of each of ``--methods`` (its own
    config: the network, N_F, the distillation), each a fresh one-iteration run, all in one
    invocation on one machine, rounds alternating the order (a drift in the machine's speed
    lands on every method), so their ratios compare. The JSON: each method's seconds per
    round and their median, with the command and the machine."""
    import statistics
    import tempfile

    from byot_ray.algorithms.loop import train
    from byot_ray.config import load_config

    seed, config = args.seeds[0], _config_path(args.config)
    times: dict[str, list[float]] = {m: [] for m in args.methods}
    order = []
    for r in range(args.time_iterations):
        for m in (args.methods if r % 2 == 0 else args.methods[::-1]):
            with tempfile.TemporaryDirectory(prefix="byot_timing_") as tmp:
                cfg = load_config(config, [*overrides(args, m, seed, Path(tmp)), "max_iterations=1",
                                           "eval.every_iterations=1000000", "mlflow.report=false"],
                                  overlays=list(METHOD_SPECS[m].overlays))
                out = train(cfg, str(config), progress=False)
                (_, s), = analysis.metric_histories(out["tracking_uri"], out["mlflow_run_id"], (),
                                                    ("perf/iteration_s",))["perf/iteration_s"]
            times[m].append(round(s, 2))
            order.append(m)
            print(f"[learning_minatar] round {r + 1}: one iteration of {m} in {s:.1f} s", flush=True)
    data = {"what": "seconds per training iteration, each method a fresh one-iteration run, timed side by side",
            "command": command, "machine": machine(), "date": datetime.now(timezone.utc).date().isoformat(),
            "config": _config_id(config), "seed": seed, "extra": list(args.extra), "order": order,
            "methods": {m: {"iteration_s": t, "median_s": statistics.median(t)} for m, t in times.items()}}
    write_json(_path(args.timing), data, indent=2)
    print(f"[learning_minatar] wrote {_path(args.timing)}", flush=True)
    return data


# --------------------------------------------------------------------------- summarising


def _mean(xs) -> float:
    xs = list(xs)
    return float(sum(xs) / len(xs)) if xs else math.nan


def _finite(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def expert_scores(entries: dict, methods_seeds: dict[str, list[int]], games: list[str],
                  random: dict[str, float]) -> tuple[dict, str, list[str], dict]:
    """-> (expert score per game, "same_run" | "stored", games that fell back to the stored
    expert, per-game same-run expert means). Same run: the mean over the finished seeds of
    ppo_experts' final score. A game whose same-run expert is not above random (an ENS
    denominator <= 0: tiny budgets) falls back to the stored expert for that game."""
    from byot_ray.reporting.references import minatar_reference_scores

    stored = minatar_reference_scores("expert")
    seeds = methods_seeds.get("ppo_experts", [])
    if not seeds:
        missing = [g for g in games if g not in stored]
        if missing:
            raise SystemExit(f"no ppo_experts results and no stored expert reference for {missing}: "
                             "add ppo_experts to --methods")
        return {g: stored[g] for g in games}, "stored", [], {}
    same = analysis.mean_over_runs((entries[_key("ppo_experts", s)]["final"] for s in seeds), games)
    expert, kind, fallback = analysis.expert_reference(same, random, stored)  # "stored": not experts yet
    return expert, kind, fallback, same


def _curve(entries: list[dict], key: str) -> dict:
    """Mean / min / max across seeds at the steps every seed logged."""
    return analysis.seed_band([e["history"].get(key, []) for e in entries])


def _aggregates(per_seed_ens: dict[str, list[float]]) -> dict:
    from byot_ray.reporting.metrics import AGGREGATES, aggregate_with_ci

    agg = aggregate_with_ci(per_seed_ens)
    out = {}
    for stat in AGGREGATES:
        out[stat] = agg[stat]["point"]
        out[f"{stat}_ci"] = agg[stat]["ci"]
    return out


def _reference_block(es: list[dict], games: list[str], random: dict, fixed: dict) -> dict:
    """A method's scores normalised by the fixed reference, (score - random) / (reference -
    random), with intervals that resample the reference's seeds and scores as well as the
    method's (``byot_ray.reporting.metrics.reference_normalized_ci``)."""
    from byot_ray.reporting.metrics import AGGREGATES, reference_normalized_ci
    from byot_ray.reporting.references import reference_points, reference_scores

    points, ref = reference_points(fixed), reference_scores(fixed)
    raw = {g: [e["final"][g] for e in es] for g in games}
    out = {"definition": "(score - random) / (fixed reference - random), greedy reference",
           "per_game": {g: _mean((v - random[g]) / (ref[g] - random[g]) for v in raw[g]) for g in games}}
    for i, stat in enumerate(AGGREGATES):
        p, lo, hi = reference_normalized_ci(raw, random, points, stat, seed=i)
        out[stat], out[f"{stat}_ci"] = p, [lo, hi]
    return out


def diagnostics(entries: list[dict], games: list[str], expert: dict, random: dict) -> dict:
    """BYOT (and centroid) per-iteration diagnostics, mean over seeds.

    * KL before / after distillation: mean over games of ``distill/kl_before/<game>`` and
      ``distill/kl/<game>`` at each iteration.
    * Teacher gain of a phase ending at step s: ``train/return/<game>`` at s (the teacher
      spawned from the student of step s - one iteration) minus the student's evaluation
      at s - one iteration (only where that step was evaluated), raw and in ENS units.
    * Distillation gap: the student's evaluation at s minus the teacher's return at s.
    """
    per_iter = entries[0]["steps_per_iteration"]
    hists = [{k: dict((int(s), v) for s, v in pts) for k, pts in e["history"].items()} for e in entries]
    out: dict = {}
    kl_b = [_curve(entries, f"distill/kl_before/{g}") for g in games]
    kl_a = [_curve(entries, f"distill/kl/{g}") for g in games]
    if all(c["steps"] for c in kl_b + kl_a):
        steps = kl_b[0]["steps"]
        out["kl"] = {
            "steps": steps,
            "before_mean": [_mean(c["mean"][i] for c in kl_b) for i in range(len(steps))],
            "after_mean": [_mean(c["mean"][i] for c in kl_a) for i in range(len(steps))],
            "per_game": {g: {"before": b["mean"], "after": a["mean"]} for g, b, a in zip(games, kl_b, kl_a)},
        }

    # how long each phase distilled (a KL-bounded distillation that never stops early runs to its cap)
    logged = [v for e in entries for _, v in e["history"].get("distill/steps", [])]
    if logged:
        out["distill_steps"] = {**_curve(entries, "distill/steps"), "phases": len(logged),
                                "fewest": min(logged), "most": max(logged)}

    def ens_delta(g: str, d: float) -> float:
        return d / (expert[g] - random[g])

    phases = []
    steps = sorted(set.intersection(*(set(h.get(f"train/return/{games[0]}", {})) for h in hists)))
    for s in steps:
        prev = s - per_iter
        gains, gaps = {}, {}
        for g in games:
            tr = [h.get(f"train/return/{g}", {}).get(s) for h in hists]
            ev_prev = [h.get(f"eval/score/{g}", {}).get(prev) for h in hists]
            ev_now = [h.get(f"eval/score/{g}", {}).get(s) for h in hists]
            if all(v is not None for v in tr + ev_prev):
                gains[g] = _mean(t - e for t, e in zip(tr, ev_prev))
            if all(v is not None for v in tr + ev_now):
                gaps[g] = _mean(e - t for t, e in zip(tr, ev_now))
        if len(gains) == len(games) or len(gaps) == len(games):
            row = {"step": s, "student_eval_step": prev}
            if len(gains) == len(games):
                row["teacher_gain"] = gains
                row["teacher_gain_ens_mean"] = _mean(ens_delta(g, v) for g, v in gains.items())
            if len(gaps) == len(games):
                row["distill_gap"] = gaps
                row["distill_gap_ens_mean"] = _mean(ens_delta(g, v) for g, v in gaps.items())
            phases.append(row)
    out["phases"] = phases
    out["notes"] = (
        "teacher_gain = train/return at step s (the teacher fine-tuned from the student of "
        "step s - one iteration) - the student's eval score at s - one iteration; "
        "distill_gap = student's eval at s - train/return at s. Caveat: train/return is the "
        "mean of the last max(num_envs, 16) finished training episodes (stochastic policy, "
        "training env settings, episodes that may have started before the spawn or in an "
        "earlier phase), while eval is greedy whole games on the evaluation envs; "
        "so the two are not strictly comparable. ENS units use the same expert reference as "
        "the scores. Values are means over seeds.")
    return out


def training_vs_experts(entries: list[dict], expert_entries: list[dict], games: list[str],
                        random: dict[str, float], last: int = 3) -> dict:
    """Where a method's score is lost: its acting policy during training against the
    experts' at the same steps, both measured the same way.

    ``train/return/<game>`` of every method is the mean return of the last finished
    training episodes (stochastic policy, training envs): BYOT's is its teachers' (each
    fine-tuned from the student for one phase), multi-task PPO's and PCGrad's is the shared
    network's, the experts' is the expert's. Each is averaged over the last ``last`` logged
    steps and the seeds (one logged step is 16 episodes: noisy). ``train_ens`` puts it on
    the experts' training scale, (train - random) / (expert train - random): below 1 the
    method's policy already trains behind the experts, so the loss is in the learning, not
    in the distillation (whose part is ``distill_kl``, BYOT's KL left after distilling).
    """
    def late(es: list[dict], key: str) -> float:
        vals = []
        for e in es:
            pts = sorted(e["history"].get(key, []))[-last:]
            if not pts:
                return math.nan
            vals.append(_mean(v for _, v in pts))
        return _mean(vals)

    out = {}
    for g in games:
        mine, theirs = late(entries, f"train/return/{g}"), late(expert_entries, f"train/return/{g}")
        row = {"train_return": _finite(mine), "expert_train_return": _finite(theirs)}
        denom = theirs - random[g]
        row["train_ens"] = _finite((mine - random[g]) / denom) if denom > 0 else None
        kl = late(entries, f"distill/kl/{g}")
        if math.isfinite(kl):
            row["distill_kl"] = kl
        out[g] = row
    return out


def summarize(cache: dict, args: argparse.Namespace, command: str, seeds: list[int] | None = None) -> dict | None:
    """The results table of ``seeds`` (default ``args.seeds``); None where none is finished."""
    from byot_ray.reporting.metrics import aggregate
    from byot_ray.reporting.references import minatar_reference_scores

    want = settings(args)
    seeds_asked = list(args.seeds if seeds is None else seeds)
    entries = {k: e for k, e in with_settings(cache, want).items() if e["seed"] in seeds_asked}
    entries, final_missing = _scored({k: e for k, e in entries.items() if e["method"] in args.methods},
                                     args.final_episodes)
    methods_seeds = {m: [s for s in seeds_asked if _key(m, s) in entries] for m in args.methods}
    done = {m: s for m, s in methods_seeds.items() if s}
    if not done:
        return None
    first = entries[_key(*next((m, s[0]) for m, s in done.items()))]
    games = first["games"]
    random = minatar_reference_scores("random")
    missing = [g for g in games if g not in random]
    if missing:
        raise SystemExit(f"no stored random reference for {missing} (a MinAtar benchmark)")
    expert, ref_kind, fallback, same_run = expert_scores(entries, methods_seeds, games, random)

    def ens(g: str, score: float) -> float:
        return (score - random[g]) / (expert[g] - random[g])

    from byot_ray.reporting.references import MIN_REFERENCE_RANGE, minatar_ppo_reference, reference_scores

    fixed = minatar_ppo_reference(_path(args.reference))
    fixed_scores = None if fixed is None else reference_scores(fixed)

    methods = {}
    for m, seeds in done.items():
        es = [entries[_key(m, s)] for s in seeds]
        per_seed_ens = {g: [ens(g, e["final"][g]) for e in es] for g in games}
        ratio = {g: [e["final"][g] / random[g] for e in es] for g in games}
        res = _aggregates(per_seed_ens)
        rand_agg = aggregate(ratio)
        res.update({
            "per_game": {g: _mean(e["final"][g] for e in es) for g in games},
            "per_game_ens": {g: _mean(v) for g, v in per_seed_ens.items()},
            # sampling its actions, where every seed's final policy was played so too
            "per_game_sampled": ({g: _mean(e["final_eval"]["sampled"][g]["score"] for e in es) for g in games}
                                 if all("sampled" in e.get("final_eval", {}) for e in es) else None),
            "per_seed": {str(s): {"per_game": e["final"], "per_game_ens": {g: ens(g, e["final"][g]) for g in games},
                                  **({"per_game_run_eval": e["final_logged"]} if "final_logged" in e else {}),
                                  **aggregate({g: ens(g, e["final"][g]) for g in games}),
                                  "wall_s": e["wall_s"], "resumed": e["resumed"],
                                  "sum_iteration_s": e["sum_iteration_s"], "iterations": e["iterations"],
                                  "env_steps_per_game": e["env_steps_per_game"],
                                  "mlflow_run_id": e["mlflow_run_id"], "run_dir": e["run_dir"]}
                         for s, e in zip(seeds, es)},
            "wall_s": round(sum(e["wall_s"] for e in es), 2),
            "wall_s_per_seed": round(_mean(e["wall_s"] for e in es), 2),
            "mean_iteration_s": _finite(_mean(v for e in es for _, v in e["history"].get("perf/iteration_s", []))),
            "seeds_done": seeds,
            "missing_seeds": [s for s in seeds_asked if s not in seeds],
            "iterations": es[0]["iterations"], "env_steps_per_game": es[0]["env_steps_per_game"],
            "random_normalized": {
                "definition": "final eval score / stored random score (1 = random level)",
                "per_game": {g: _mean(v) for g, v in ratio.items()}, **rand_agg},
            "curves": {"eval_score": {g: _curve(es, f"eval/score/{g}") for g in games},
                       "train_return": {g: _curve(es, f"train/return/{g}") for g in games}},
        })
        if fixed is not None:
            res["reference_normalised"] = _reference_block(es, games, random, fixed)
        methods[m] = res
    out = {
        "budget_per_game": args.budget, "seeds": seeds_asked, "seed_role": _role_of(seeds_asked),
        "command": command, "machine": machine(),
        # where each unit trained (the cache travels between machines; units from before this key: unknown)
        "unit_machines": {m: {str(s): entries[_key(m, s)].get("machine") for s in methods[m]["seeds_done"]}
                          for m in methods},
        "expert_reference": ref_kind, "methods": methods,
        "env_steps_per_game": first["env_steps_per_game"], "iterations": first["iterations"],
        "steps_per_iteration": first["steps_per_iteration"], "config": want["config"],
        "eval_every": args.eval_every, "eval_episodes": args.eval_episodes, "extra_overrides": args.extra,
        "final_eval_episodes": args.final_episodes or args.eval_episodes,
        "final_eval": ("every unit's final policy played again for final_eval_episodes whole games per game "
                       "(the run's evaluation protocol and seeds); per_game and every ENS use those scores"
                       if args.final_episodes else "the run's last evaluation (eval_episodes games per game)"),
        "final_eval_missing": final_missing,
        "games": games, "random_scores": {g: random[g] for g in games}, "expert_scores": expert,
        "same_run_expert_scores": same_run, "expert_reference_fallback_games": fallback,
        "primary_normaliser": "fixed_reference" if fixed is not None else "same_budget_experts",
        "fixed_reference": None if fixed is None else {
            "path": _config_id(_path(args.reference)), "scores": fixed_scores,
            "seeds": fixed["seeds"], "budget_per_game": fixed["budget_per_game"],
            "env_steps_per_game": fixed.get("env_steps_per_game", fixed["budget_per_game"]), "episodes": fixed["episodes"],
            "sub_point_games": [g for g in games if fixed_scores[g] - random[g] < MIN_REFERENCE_RANGE]},
        "same_budget_sub_point_games": [g for g in games if expert[g] - random[g] < MIN_REFERENCE_RANGE],
        "complete": all(len(done.get(m, [])) == len(seeds_asked) for m in args.methods),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "notes": (
            "Aggregates are of ENS (fractions; 0 = random, 1 = expert): ENS = (score - random) / "
            "(expert - random) with random = stored uniform-random reference and expert = "
            + ("the mean over seeds of ppo_experts' final per-game eval score in this benchmark "
               "(so ppo_experts' own ENS is ~1 by construction)"
               if ref_kind == "same_run" else "the stored expert reference (byot_ray/data/minatar_reference.json)"
               + ("" if same_run else "; ppo_experts was not run"))
            + (f"; games {fallback} use the stored expert because the same-run ppo_experts "
               "score was not above random there" if fallback else "")
            + ". CIs: stratified bootstrap over seeds (2000 reps, 95%); one seed gives a "
            "zero-width CI. per_game: mean raw final eval score over seeds. wall_s: sum over "
            "seeds of each run's wall time in this process (a resumed run counts only its last "
            "attempt; sum_iteration_s from MLflow perf/iteration_s covers every iteration)."),
    }
    diag = {m: diagnostics([entries[_key(m, s)] for s in done[m]], games, expert, random)
            for m, spec in METHOD_SPECS.items() if spec.algo in ("byot", "centroid") and m in done}
    if diag:
        out["diagnostics"] = diag
    if "ppo_experts" in done:
        experts = [entries[_key("ppo_experts", s)] for s in done["ppo_experts"]]
        out["training_vs_experts"] = {
            "last_logged_steps": 3,
            "notes": " ".join(training_vs_experts.__doc__.split()),
            "methods": {m: training_vs_experts([entries[_key(m, s)] for s in seeds], experts, games, random)
                        for m, seeds in done.items() if m != "ppo_experts"}}
    return out


def final_evaluation(entry: dict, episodes: int) -> dict:
    """The unit's final policy (student, or each game's expert) played for ``episodes``
    whole games per game by the run's evaluation protocol and seeds (greedy on MinAtar-5,
    the paper's protocol: ``per_game``) and again sampling its actions (``sampled``, the second reading that
    training returns and published actor-critic curves are comparable with)."""
    import torch

    from byot_ray.learning.evaluation import evaluate_games, free_cores, run_policies

    run_dir = Path(entry["run_dir"])
    if not (run_dir / "DONE").exists():
        raise SystemExit(f"--final-episodes {episodes}: {_key(entry['method'], entry['seed'])} has no finished "
                         f"run folder here ({run_dir}); re-run it, or pass --final-episodes 0")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the run's evaluator: the same floating-point sums
    try:
        cfg, games, policies = run_policies(run_dir)
        played = evaluate_games(cfg, games, policies, cfg.seed, episodes, workers=free_cores())  # games at once
        sampled = evaluate_games(cfg, games, policies, cfg.seed, episodes, greedy=False, workers=free_cores())
    finally:
        torch.set_num_threads(threads)
    return {"episodes": episodes, "per_game": played, "sampled": sampled}


def log_final(entry: dict) -> None:
    """The unit's final replay into its MLflow run (``analysis.log_final_evaluation``), so the
    report of the runs (``--report``, ``python -m byot_ray.report``) scores them as the JSON does."""
    analysis.log_final_evaluation(entry["tracking_uri"], entry["mlflow_run_id"], entry["final_eval"],
                                  entry["env_steps_per_game"])


def play_final(entry: dict, episodes: int) -> None:
    """``entry``'s final policy played for ``episodes`` games per game, kept in the entry and
    logged into its MLflow run."""
    entry["final_eval"] = final_evaluation(entry, episodes)
    log_final(entry)


def reevaluate_finals(cache: dict, args: argparse.Namespace, cache_path: Path, snapshot: Path | None) -> None:
    """Give every finished unit of ``args.methods`` its ``--final-episodes`` evaluation
    (kept in the cache: done once per unit)."""
    want = settings(args)
    for key, e in cache["entries"].items():
        if not same_setting(e["settings"], want) or e["method"] not in args.methods or e["seed"] not in args.seeds \
                or e.get("final_eval", {}).get("episodes") == args.final_episodes:
            continue
        t = time.perf_counter()
        play_final(e, args.final_episodes)
        save_cache(cache_path, cache)
        if snapshot is not None:
            save_snapshot(snapshot, cache)
        print(f"[learning_minatar] {key}: final policy played {args.final_episodes} games per game "
              f"({time.perf_counter() - t:.0f} s): " + ", ".join(
                  f"{g} {v['score']:.2f}" for g, v in e["final_eval"]["per_game"].items()), flush=True)


def _scored(entries: dict, final_episodes: int) -> tuple[dict, list[str]]:
    """The entries with ``final`` = the scores the results use: the ``final_episodes``
    re-evaluation where the unit has it (the run's own last evaluation is kept as
    ``final_logged``), and the keys of the units that lack it."""
    if not final_episodes:
        return entries, []
    out, missing = {}, []
    for k, e in entries.items():
        fe = e.get("final_eval")
        if fe and fe.get("episodes") == final_episodes:
            out[k] = {**e, "final_logged": e["final"], "final": {g: v["score"] for g, v in fe["per_game"].items()}}
        else:
            out[k] = e
            missing.append(k)
    return out, missing


# --------------------------------------------------------------------------- plot


def primary(summary: dict, r: dict) -> dict:
    """A method's aggregates by the summary's primary normaliser: the fixed reference where the
    table exists (``reference_normalised``), else the same-budget experts' ENS (``r`` itself)."""
    return r["reference_normalised"] if summary.get("fixed_reference") is not None else r


def plot(summary: dict, path: Path) -> None:
    """The results figure (``byot_ray.reporting.analysis.bars_and_curves_figure``): each method's IQM
    with its 95% interval by the primary normaliser (the fixed reference where it exists, else
    the same-budget experts), and every game's evaluation curves beside that reference's scores."""
    import matplotlib.pyplot as plt

    fixed = summary.get("fixed_reference")
    if fixed is not None:
        ref, lines = (f"fixed reference ({fixed['env_steps_per_game']:,} steps/game, seeds "
                      f"{', '.join(map(str, fixed['seeds']))})"), fixed["scores"]
        ylabel, line_label = "IQM normalised score, fixed reference (95% CI)", "fixed reference"
    else:
        ref = "same-run experts" if summary["expert_reference"] == "same_run" else "stored experts"
        lines, ylabel, line_label = summary["expert_scores"], "IQM expert-normalised score (95% CI)", "expert reference"
    methods = [analysis.MethodBars(METHOD_SPECS[m].label, METHOD_SPECS[m].color, primary(summary, r)["iqm"],
                                   tuple(primary(summary, r)["iqm_ci"]),
                                   r["curves"]["eval_score"]) for m, r in summary["methods"].items()]
    title = (f"MinAtar-{len(summary['games'])}, {summary['env_steps_per_game']:,} steps/game\n"
             f"{summary['seed_role']} seeds {summary['seeds']}, normalised by\n{ref}\n"
             f"final policies over {summary.get('final_eval_episodes', summary['eval_episodes'])} games per game")
    fig = analysis.bars_and_curves_figure(methods, summary["games"], summary["random_scores"],
                                          lines, title, ylabel, path, reference_label=line_label)
    plt.close(fig)


# Settings scored on dev seeds before the cache kept every setting: the 327,680-step study of
# the earlier evaluation protocol (its units are gone; its JSON is committed). They count in
# the ledger, with their scores as that JSON has them (not comparable to today's protocol).
EARLIER_STUDIES = ("benchmarks/results/learning_minatar_327k_old_protocol.json",)


def _ledger_score(per_seed: dict[int, dict[str, float]], fixed: dict | None, ref_name: str | None) -> dict:
    """A setting's dev score for the ledger: IQM over games and seeds of the score normalised
    by the fixed reference where it exists (else by the stored expert, said so), and the raw
    per-game means."""
    from byot_ray.reporting.metrics import aggregate
    from byot_ray.reporting.references import minatar_reference_scores, reference_scores

    random = minatar_reference_scores("random")
    if fixed is not None:
        ref = reference_scores(fixed)
    else:
        ref, ref_name = minatar_reference_scores("expert"), "the stored expert (byot_ray/data/minatar_reference.json)"
    games = sorted(next(iter(per_seed.values())))
    norm = {g: [(sc[g] - random[g]) / (ref[g] - random[g]) for sc in per_seed.values()] for g in games}
    return {"iqm": aggregate(norm)["iqm"], "normalised_by": ref_name,
            "per_game": {g: _mean(sc[g] for sc in per_seed.values()) for g in games}}


def ledger(cache: dict, reference: Path | None = None) -> list[dict]:
    """Every setting tried on dev seeds, per method: its overrides, budget, the dev seeds it ran
    on and its dev score. Units on test seeds never enter it (nothing is chosen by them)."""
    from byot_ray.reporting.references import minatar_ppo_reference

    fixed = minatar_ppo_reference(reference) if reference is not None else None
    fixed_name = None if fixed is None else f"the fixed reference ({_config_id(reference)}, greedy)"
    groups: dict[tuple[str, str], list[dict]] = {}
    for e in cache["entries"].values():
        if e["seed"] in DEV_SEEDS:
            groups.setdefault((e["method"], e["settings"]["config_digest"]), []).append(e)
    rows = []
    for (method, dg), es in groups.items():
        es = sorted(es, key=lambda e: e["seed"])
        st = es[0]["settings"]
        per_seed = {e["seed"]: ({g: v["score"] for g, v in e["final_eval"]["per_game"].items()}
                                if e.get("final_eval") else e["final"]) for e in es}  # its longest play
        played = sorted({(e.get("final_eval") or {}).get("episodes", st["eval_episodes"]) for e in es})
        spec = METHOD_SPECS.get(method)
        rows.append({
            "method": method, "algo": spec.algo if spec else method, "setting": digest(st),
            "overrides": [*es[0].get("method_overrides", spec.overrides if spec else ()), *st["extra"]],
            "budget_per_game": st["budget"], "config": st["config"], "config_digest": st["config_digest"],
            "dev_seeds": [e["seed"] for e in es], "games_per_game": played,
            "dev_score": _ledger_score(per_seed, fixed, fixed_name), "source": "cache",
        })
    for study in EARLIER_STUDIES:
        path = _path(study)
        if not path.exists():
            continue
        old = json.loads(path.read_text())
        for method, r in old["methods"].items():
            spec = METHOD_SPECS.get(method)
            rows.append({
                "method": method, "algo": spec.algo if spec else method, "setting": None,
                "overrides": list(spec.overrides if spec else ()) + list(old.get("extra_overrides", [])),
                "budget_per_game": old["budget_per_game"], "config": old["config"], "config_digest": None,
                "dev_seeds": r["seeds_done"], "games_per_game": [old["eval_episodes"]],
                "dev_score": {"iqm": r["iqm"], "normalised_by": "that study's same-run experts (earlier protocol)",
                              "per_game": r["per_game"]},
                "source": study,
            })
    rows.sort(key=lambda r: (r["algo"], r["method"], r["budget_per_game"], r["setting"] or ""))
    return rows


def published_anchors() -> dict:
    """The published MinAtar scores (``byot_ray/data/reference/minatar_published.json``)."""
    from byot_ray.reporting.references import REFERENCE_DIR

    return json.loads((REFERENCE_DIR / "minatar_published.json").read_text())


def _role_of(seeds: list[int]) -> str:
    roles = {seed_role(s) for s in seeds}
    return roles.pop() if len(roles) == 1 else "mixed"


def results(cache: dict, args: argparse.Namespace, command: str) -> dict:
    """The benchmark's JSON: the test-seed table (the one to report) and the dev-seed table
    (labelled as such: settings were chosen by it), each from its own seeds only, and the
    tuning ledger of every setting tried on dev seeds."""
    dev = [s for s in args.seeds if seed_role(s) == "dev"]
    test = [s for s in args.seeds if seed_role(s) == "test"]
    tables = {role: summarize(cache, args, command, seeds) if seeds else None
              for role, seeds in (("test", test), ("dev", dev))}
    if not any(tables.values()):
        raise SystemExit("no finished (method, seed) with these settings in the cache")
    lead = tables["test"] or tables["dev"]
    published = published_anchors()
    return {"command": command, "machine": machine(), "date": lead["date"],
            "protocol": {"dev_seeds": list(DEV_SEEDS), "test_seeds": list(TEST_SEEDS),
                         "test_methods": TEST_METHODS,
                         "rule": "settings are chosen on dev seeds only; the reported table is the test "
                                 "seeds', which nothing was chosen by"},
            "seeds": {"dev": dev, "test": test}, "reported": "test" if tables["test"] else "dev",
            "test": tables["test"], "dev": tables["dev"], "ledger": ledger(cache, _path(args.reference)),
            "targets": {role: targets(t, published) for role, t in tables.items() if t is not None},
            **({"ablations": ablations(lead, args)} if any(METHOD_SPECS[m].ablates for m in args.methods) else {})}


def parameters(args: argparse.Namespace, method: str) -> int:
    """The parameter count of ``method``'s network on ``--config``'s games (shapes only)."""
    import torch

    from byot_ray.config import load_config
    from byot_ray.envs.suites import resolve_games
    from byot_ray.learning.model_setup import ModelShape, make_model
    from byot_ray.learning.models import count_parameters

    cfg = load_config(_config_path(args.config), overlays=list(METHOD_SPECS[method].overlays))
    with torch.device("meta"):
        return count_parameters(make_model(cfg, ModelShape.for_games(cfg, resolve_games(cfg.suite, cfg.games))))


def ablations(summary: dict, args: argparse.Namespace) -> dict:
    """The paper's ablations (``byot_ray.reporting.ablations``) of the reported table: each
    ablation method of ``--methods`` against ``ABLATED``."""
    from byot_ray.reporting.ablations import CLAIMS, MARGIN, RULE, ablation_rows

    claims = [c for c in CLAIMS if c.method in args.methods]
    counts = {m: parameters(args, m) for m in [ABLATED, *(c.method for c in claims)]}
    timing = _path(args.timing)
    timed = json.loads(timing.read_text()) if timing.exists() else None
    if timed is not None and timed["config"] != _config_id(_config_path(args.config)):
        timed = None  # another config's iterations
    return {"rule": RULE, "margin": MARGIN, "base": ABLATED, "seed_role": summary["seed_role"],
            "timing": None if timed is None else {k: timed[k] for k in ("command", "machine", "date")},
            "rows": ablation_rows(summary, ABLATED, counts, claims,
                                  iteration_s=timed and {m: t["median_s"] for m, t in timed["methods"].items()})}


def render(cache: dict, args: argparse.Namespace, command: str) -> dict:
    data = results(cache, args, command)
    write_json(_path(args.out), data, indent=2)
    plot(data[data["reported"]], _path(args.plot))
    return data


def print_summary(summary: dict) -> None:
    """The console table, by the primary normaliser (the fixed reference where it exists)."""
    fixed = summary.get("fixed_reference") is not None
    name = "IQM, fixed ref." if fixed else "IQM ENS"
    print(f"\n{'method':<20} {name:>15} {'95% CI':>17} {'median':>8} {'mean':>8} {'wall s':>9}")
    for m, r in summary["methods"].items():
        p = primary(summary, r)
        print(f"{m:<20} {p['iqm']:>15.3f} [{p['iqm_ci'][0]:>7.3f}, {p['iqm_ci'][1]:>7.3f}] "
              f"{p['median']:>8.3f} {p['mean']:>8.3f} {r['wall_s']:>9.1f}")


def markdown_table(summary: dict) -> str:
    """The README's results table: aggregates with CIs, then raw per-game scores. Where the
    fixed reference exists its IQM leads (the primary reading, with its median and mean),
    and the same-budget experts' IQM ENS follows as the second."""
    games = summary["games"]
    pct = lambda x: f"{100 * x:.1f}%"  # noqa: E731
    ci = lambda r: f"{pct(r['iqm'])} [{pct(r['iqm_ci'][0])}, {pct(r['iqm_ci'][1])}]"  # noqa: E731
    role = summary["seed_role"]
    fixed = summary.get("fixed_reference") is not None
    header = [f"method ({role} seeds {', '.join(map(str, summary['seeds']))})",
              *(["IQM, fixed reference [95% CI]"] if fixed else []),
              "IQM ENS" + (", same-budget experts" if fixed else "") + " [95% CI]", "median", "mean",
              *games, "wall (all seeds)"]
    rows = []
    for m, r in summary["methods"].items():
        p = primary(summary, r)
        seeds = f" ({len(r['seeds_done'])} seeds)" if len(r["seeds_done"]) != len(summary["seeds"]) else ""
        rows.append([f"{METHOD_SPECS[m].label}{seeds}", *([ci(p)] if fixed else []), ci(r),
                     pct(p["median"]), pct(p["mean"]), *(f"{r['per_game'][g]:.2f}" for g in games),
                     f"{r['wall_s'] / 60:.1f} min"])
    rows.append(["random (stored reference)", *(["0%"] if fixed else []), "0%", "0%", "0%",
                 *(f"{summary['random_scores'][g]:.2f}" for g in games), ""])
    return analysis.markdown_table(header, rows)


#: The published MinAtar anchors beside ours (byot_ray/data/reference/minatar_published.json:
#: source, its agent, how its numbers were measured; docs/minatar_published.md says more).
PUBLISHED_ANCHORS = (
    ("minatar_paper", "DQN", "MinAtar paper's DQN", "training return, epsilon-greedy (0.1), last 100 episodes, 30 runs"),
    ("minatar_paper", "AC(0.8)", "MinAtar paper's AC(lambda=0.8)", "training return, sampled, last 100 episodes, 30 runs"),
    ("gymnax_blines", "PPO_lr5e-4_default", "gymnax-blines' PPO", "evaluation return, sampled, 164 episodes, 1 seed"),
)


def anchors_table(summary: dict, fixed: dict | None, published: dict, methods: tuple[str, ...] = ()) -> str:
    """Our raw per-game scores at the benchmark budget (the experts, greedy and sampled, and
    ``methods`` greedy) and the fixed reference's at its budget, beside the published agents
    of :data:`PUBLISHED_ANCHORS` at 1M and 5M steps, each row naming how it was measured.
    Ours: whole games from reset, sticky actions 0.1, difficulty ramping, as the anchors."""
    from byot_ray.reporting.references import reference_scores

    games = summary["games"]
    played = (f"{summary['seed_role']} seeds {', '.join(map(str, summary['seeds']))}, "
              f"{summary['final_eval_episodes']} games each")
    num = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    rows = []

    def ours(label, budget, play, scores, how):
        rows.append([label, budget, play, *(num(scores.get(g)) for g in games), how])

    budget = f"{summary['env_steps_per_game'] / 1e6:.2f}M"
    experts = summary["methods"].get("ppo_experts")
    if experts:
        ours("PPO experts (ours)", budget, "greedy", experts["per_game"], played)
        if experts.get("per_game_sampled"):
            ours("PPO experts (ours)", budget, "sampled", experts["per_game_sampled"], played)
    for m in methods:
        if m in summary["methods"]:
            ours(f"{METHOD_SPECS[m].label} (ours)", budget, "greedy", summary["methods"][m]["per_game"], played)
    if fixed is not None:
        ref_budget = f"{fixed['env_steps_per_game'] / 1e6:.2f}M"
        how = f"reference seeds {', '.join(map(str, fixed['seeds']))}, {fixed['episodes']} games each"
        for play in ("greedy", "sampled"):
            ours("PPO reference (ours)", ref_budget, play, reference_scores(fixed, play), how)
    for at in ("1M", "5M"):
        for source, agent, label, how in PUBLISHED_ANCHORS:
            scores = published["scores"][source][agent][at]
            rows.append([label, at, "", *(num(scores.get(g)) for g in games), how])
    return analysis.markdown_table(["agent", "env steps per game", "our play", *games, "how it was measured"], rows)


def targets(summary: dict, published: dict) -> dict:
    """The benchmark's targets read on one table (the test seeds' is the one that counts),
    each with the numbers that decide it, by the table's primary normaliser: BYOT's choice at
    least the same-budget experts' IQM, and its interval's low end above each baseline choice's
    high end; each method's raw per-game scores at or above the MinAtar paper's DQN at 1M frames
    on all games but one (4 of MinAtar's 5); no game normalised by a reference less than a
    point above random. A target whose rows are not in the table is left out."""
    ms = summary["methods"]
    p = {m: primary(summary, r) for m, r in ms.items()}
    byot = next((m for m in CHOSEN if METHOD_SPECS[m].algo == "byot" and m in ms), None)
    baselines = [m for m in CHOSEN if m != byot and m in ms]
    out = {"normaliser": summary["primary_normaliser"], "seed_role": summary["seed_role"], "seeds": summary["seeds"]}
    if byot and "ppo_experts" in ms:
        out["byot_at_least_experts"] = {
            "byot": byot, "byot_iqm": p[byot]["iqm"], "experts_iqm": p["ppo_experts"]["iqm"],
            "met": p[byot]["iqm"] >= p["ppo_experts"]["iqm"]}
    if byot and baselines:
        low, highs = p[byot]["iqm_ci"][0], {m: p[m]["iqm_ci"][1] for m in baselines}
        out["byot_ci_above_baselines"] = {"byot": byot, "byot_ci_low": low, "baselines_ci_high": highs,
                                          "met": all(low > h for h in highs.values())}
    dqn = published["scores"]["minatar_paper"]["DQN"]["1M"]
    games = [g for g in summary["games"] if dqn.get(g) is not None]
    above = {m: [g for g in games if r["per_game"][g] >= dqn[g]] for m, r in ms.items()}
    needed = max(len(games) - 1, 1)
    out["dqn_1m"] = {"dqn_1m": {g: dqn[g] for g in games}, "needed": needed, "games_at_or_above": above,
                     "met": {m: len(v) >= needed for m, v in above.items()}}
    fixed = summary.get("fixed_reference")
    sub = fixed["sub_point_games"] if fixed is not None else summary["same_budget_sub_point_games"]
    out["no_sub_point_reference"] = {"sub_point_games": sub, "met": not sub}
    return out


def targets_markdown(t: dict) -> str:
    """The targets as a table: each, its numbers, met or missed."""
    pct = lambda x: f"{100 * x:.1f}%"  # noqa: E731
    yes = lambda b: "met" if b else "**missed**"  # noqa: E731
    label = lambda m: METHOD_SPECS[m].label  # noqa: E731
    rows = []
    if "byot_at_least_experts" in t:
        r = t["byot_at_least_experts"]
        rows.append([f"{label(r['byot'])}: IQM at least the same-budget experts'",
                     f"{pct(r['byot_iqm'])} against {pct(r['experts_iqm'])}", yes(r["met"])])
    if "byot_ci_above_baselines" in t:
        r = t["byot_ci_above_baselines"]
        rows.append([f"{label(r['byot'])}: its interval's low end above each baseline choice's high end",
                     f"{pct(r['byot_ci_low'])} against " + ", ".join(
                         f"{pct(h)} ({label(m)})" for m, h in r["baselines_ci_high"].items()), yes(r["met"])])
    d = t["dqn_1m"]
    for m, gs in d["games_at_or_above"].items():
        rows.append([f"{label(m)}: raw score at or above the MinAtar paper's DQN at 1M on {d['needed']} "
                     f"of {len(d['dqn_1m'])} games", f"{len(gs)}: " + (", ".join(gs) or "none"), yes(d["met"][m])])
    s = t["no_sub_point_reference"]
    rows.append(["no game normalised by a reference under a point above random",
                 ", ".join(s["sub_point_games"]) or "none", yes(s["met"])])
    return analysis.markdown_table([f"target ({t['seed_role']} seeds {', '.join(map(str, t['seeds']))})",
                                    "measured", "verdict"], rows)


# The Atari Table I PPO values configs/minatar5.yaml carried before MinAtar's PPO was tuned: units
# trained with all five as overrides are the earlier (untuned) record, not screens on the tuned PPO.
TABLE_I_PPO = ("finetune.lr=2.5e-4", "ppo.clip=0.1", "ppo.gamma=0.99", "ppo.minibatches=4", "ppo.gae_lambda=0.95")
FAMILIES = {"byot": "BYOT", "multitask_ppo": "multi-task PPO", "pcgrad": "PCGrad"}


def screens(rows: list[dict], budget: int, config: str) -> list[dict]:
    """The ledger's dev-seed screens at ``budget`` on the tuned PPO of ``config`` (the earlier
    Table I PPO record left out), best IQM first within each family."""
    picked = [r for r in rows if r["source"] == "cache" and r["budget_per_game"] == budget and r["config"] == config
              and r["algo"] in FAMILIES and not set(TABLE_I_PPO) <= set(r["overrides"])]
    order = list(FAMILIES)
    return sorted(picked, key=lambda r: (order.index(r["algo"]), -r["dev_score"]["iqm"]))


def own_overrides(row: dict) -> list[str]:
    """A ledger row's overrides beyond its method overlay's (what ``--set`` gave it)."""
    spec = METHOD_SPECS.get(row["method"])
    return [o for o in row["overrides"] if not spec or o not in spec.overrides]


def best_screens(rows: list[dict], budget: int, config: str, k: int) -> list[dict]:
    """Each family's ``k`` best screens at ``budget`` (the settings its confirmation runs on
    every dev seed at the full budget). Screens that trained bit-identically (the same score
    on every game: a no-op setting) are one draw, counted once under the first of them."""
    out, seen = [], set()
    for r in screens(rows, budget, config):
        draw = (r["algo"], json.dumps(r["dev_score"]["per_game"], sort_keys=True))
        if draw in seen or sum(o["family"] == r["algo"] for o in out) >= k:
            continue
        seen.add(draw)
        out.append({"family": r["algo"], "method": r["method"], "overrides": own_overrides(r),
                    "iqm": r["dev_score"]["iqm"], "dev_seeds": r["dev_seeds"]})
    return out


#: The confirmation step (benchmarks/plans/minatar_confirm.sh): each family's CONFIRMED best
#: screens at SCREEN_BUDGET on dev seed 0 train on every dev seed at the full budget.
SCREEN_BUDGET = 327_680
CONFIRMED = 2


def choose(screen_rows: list[dict], rows: list[dict], budget: int, config: str) -> tuple[list[dict], list[dict]]:
    """Each family's setting for the test seeds, by the rule written before the confirmations
    ran (docs/results/learning.md): of its :data:`CONFIRMED` best screens at
    :data:`SCREEN_BUDGET` (ranked in ``screen_rows``, the ledger against the stored experts, as
    they were screened), the one whose confirmation at ``budget`` on every dev seed has the
    higher dev score in ``rows`` (the ledger against the fixed reference); a tie goes to the
    better screen. Returns (the choices of the families whose picks are all confirmed on every
    dev seed, the picks not yet confirmed): a family is decided once its own picks are in."""
    confirmed = {(r["method"], tuple(sorted(own_overrides(r)))): r for r in rows  # overrides in any order
                 if r["source"] == "cache" and r["budget_per_game"] == budget and r["config"] == config
                 and sorted(r["dev_seeds"]) == sorted(DEV_SEEDS)}
    out: dict[str, dict] = {}
    missing = []
    for pick in best_screens(screen_rows, SCREEN_BUDGET, config, CONFIRMED):
        r = confirmed.get((pick["method"], tuple(sorted(pick["overrides"]))))
        if r is None:
            missing.append(pick)
        elif pick["family"] not in out or r["dev_score"]["iqm"] > out[pick["family"]]["iqm"]:
            out[pick["family"]] = {**pick, "screen_iqm": pick["iqm"], "iqm": r["dev_score"]["iqm"],
                                   "normalised_by": r["dev_score"]["normalised_by"], "budget_per_game": budget}
    undecided = {m["family"] for m in missing}
    return [c for f, c in out.items() if f not in undecided], missing


def _iqm_header(row: dict) -> str:
    return ("IQM, fixed reference" if row["dev_score"]["normalised_by"].startswith("the fixed reference")
            else "IQM ENS, stored experts")


def ledger_table(rows: list[dict], budget: int, config: str, second: list[dict] | None = None) -> str:
    """The ledger's dev-seed screens at ``budget`` on the tuned PPO of ``config``: one row per
    setting (method and the overrides it ran with), best IQM first within each family, each
    column named by its normaliser. ``second``: the same ledger by another normaliser, its IQM
    as a second column (the screens were ranked against the stored experts, the choice is
    made against the fixed reference)."""
    picked = screens(rows, budget, config)
    if not picked:
        return ""
    other = {(r["method"], r["setting"]): r for r in second or ()}
    games = sorted(picked[0]["dev_score"]["per_game"])
    table = []
    for r in picked:
        own = own_overrides(r)
        text = f"`{r['method']}`" + (f" (`{'`, `'.join(own)}`)" if own else "")
        also = [f"{100 * other[(r['method'], r['setting'])]['dev_score']['iqm']:.1f}%"] if other else []
        table.append([FAMILIES[r["algo"]], text, ", ".join(map(str, r["dev_seeds"])),
                      f"{100 * r['dev_score']['iqm']:.1f}%", *also, *(f"{r['dev_score']['per_game'][g]:.2f}" for g in games)])
    second_header = [_iqm_header(other[(picked[0]['method'], picked[0]['setting'])])] if other else []
    return analysis.markdown_table(["family", "setting (method + overrides)", "dev seeds", _iqm_header(picked[0]),
                                    *second_header, *games], table)


def training_table(summary: dict) -> str:
    """Per game: the experts' training return, each method's (and its training ENS), and
    BYOT's KL left after distilling: is the score lost in learning or in distillation?"""
    tv = summary.get("training_vs_experts")
    if not tv:
        return ""
    games, methods = summary["games"], tv["methods"]
    first = next(iter(methods.values()), {})
    header = ["game", "experts' training return", *(f"{METHOD_SPECS[m].label}: training return (ENS)" for m in methods)]
    table = []
    for g in games:
        cells = []
        for m, rows in methods.items():
            r = rows[g]
            kl = f", KL {r['distill_kl']:.4f}" if "distill_kl" in r else ""
            ens = "n/a" if r["train_ens"] is None else f"{100 * r['train_ens']:.0f}%"
            cells.append(f"{r['train_return']:.2f} ({ens}{kl})")
        table.append([g, f"{first[g]['expert_train_return']:.2f}", *cells])
    return analysis.markdown_table(header, table)


# --------------------------------------------------------------------------- main


def write_report(cache: dict, args: argparse.Namespace, out: Path) -> dict:
    """The report of every finished unit of ``args.methods`` whose MLflow run is in this
    machine's store or in ``--runs``' bundles (imported into it), normalised as the JSON's primary reading is: by the fixed reference where
    it exists (the report's own default, ``references.minatar_expert``), else against the
    benchmark's ppo_experts runs. It scores each run by its ``--final-episodes`` replay, as
    the JSON does (logged into the run where it is not yet); with ``--final-episodes 0`` the
    JSON scores the runs' last evaluations, and so does the report of runs never replayed."""
    from mlflow.tracking import MlflowClient

    from byot_ray.reporting.references import MINATAR_PPO_REFERENCE_JSON
    from byot_ray.reporting.report import write_report as report
    from byot_ray.reporting.run_bundle import has_run, import_run, read_bundles

    fixed = _path(args.reference)
    if fixed.exists() and fixed.resolve() != MINATAR_PPO_REFERENCE_JSON.resolve():
        raise SystemExit(f"--report normalises by the fixed reference {MINATAR_PPO_REFERENCE_JSON}; "
                         f"--reference {args.reference} is another table")

    want = settings(args)
    units = {k: e for k, e in cache["entries"].items()
             if same_setting(e["settings"], want) and e["method"] in args.methods and e["seed"] in args.seeds}
    # a unit trained on another machine: its run, from the committed bundles, into this machine's store
    local = f"sqlite:///{_path(args.work).resolve() / 'mlflow.db'}"
    bundles = read_bundles(_path(args.runs))
    for k, e in list(units.items()):
        if not has_run(e["tracking_uri"], e["mlflow_run_id"]) and k in bundles:  # its run is on another machine
            units[k] = {**e, "tracking_uri": local, "mlflow_run_id": import_run(local, bundles[k])}
    here = []
    for e in units.values():
        try:
            run = MlflowClient(tracking_uri=e["tracking_uri"]).get_run(e["mlflow_run_id"])
        except Exception:  # noqa: BLE001 - imported from a snapshot without its run's bundle
            continue
        here.append(e)
        replayed = e.get("final_eval", {}).get("episodes")
        if args.final_episodes and replayed == args.final_episodes \
                and run.data.metrics.get(f"{analysis.FINAL_PREFIX}/episodes") != replayed:
            log_final(e)  # replayed before the replay went into MLflow
    stores = {e["tracking_uri"] for e in here}
    if len(stores) > 1 or not here:
        raise SystemExit(f"--report: the finished units' runs are not in one MLflow store here ({sorted(stores)})")
    order = {m: i for i, m in enumerate(args.methods)}
    here.sort(key=lambda e: (order[e["method"]], e["seed"]))
    experts = [e["mlflow_run_id"] for e in here if e["method"] == "ppo_experts"]
    runs = [e["mlflow_run_id"] for e in here if e["method"] != "ppo_experts"] or experts
    by_experts = experts if experts and not fixed.exists() else None
    paths = report(here[0]["tracking_uri"], runs, out, log_artifacts=False, expert_run_ids=by_experts)
    how = "the fixed reference" if fixed.exists() else (f"{len(experts)} expert run(s)" if experts else "the stored experts")
    print(f"[learning_minatar] report of {len(runs)} run(s), normalised by {how}, in {out}: "
          f"{', '.join(paths)}", flush=True)
    return paths


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    command = "python benchmarks/learning_minatar.py" + (" " + shlex.join(argv) if argv else "")
    work = _path(args.work).resolve()
    cache_path = work / "partial.json"
    cache = load_cache(cache_path)
    snapshot = _path(args.snapshot)
    if snapshot.exists() and snapshot.resolve() != cache_path.resolve():
        snap = load_cache(snapshot)["entries"]
        imported = [k for k in snap if k not in cache["entries"]]
        for k in imported:
            cache["entries"][k] = snap[k]
        if imported:
            save_cache(cache_path, cache)
            print(f"[learning_minatar] imported {len(imported)} finished unit(s) from {snapshot}", flush=True)

    for other in args.imports:
        added = [k for k, e in load_cache(_path(other))["entries"].items()
                 if cache["entries"].setdefault(k, e) is e]
        print(f"[learning_minatar] imported {len(added)} unit(s) from {other}", flush=True)
        save_cache(cache_path, cache)
        if args.write_snapshot:
            save_snapshot(snapshot, cache)

    if args.export_runs:
        return {"exported": export_runs(cache, _path(args.runs))}
    if args.time_iterations:
        return time_iterations(args, command)
    if args.best_screens:  # ranked as the screens were: against the stored experts, whatever exists now
        picks = best_screens(ledger(cache), args.budget, args.config, args.best_screens)
        for b in picks:
            print(" ".join([b["method"], *b["overrides"]]))
        return {"best_screens": picks}
    if args.choose:
        from byot_ray.reporting.references import minatar_ppo_reference

        if minatar_ppo_reference(_path(args.reference)) is None:
            raise SystemExit(f"--choose scores the confirmations against the fixed reference, and "
                             f"{args.reference} does not exist: train it first (benchmarks/minatar_reference.py)")
        picks, missing = choose(ledger(cache), ledger(cache, _path(args.reference)), args.budget, args.config)
        for c in picks:
            print(" ".join([c["family"], c["method"], *c["overrides"]]), flush=True)
        if missing:
            raise SystemExit(f"--choose: {sorted({m['family'] for m in missing})} undecided: not every pick is "
                             f"confirmed on every dev seed {list(DEV_SEEDS)} at {args.budget:,} steps; missing: "
                             + "; ".join(" ".join([m["method"], *m["overrides"]]) for m in missing)
                             + " (bash benchmarks/plans/minatar_confirm.sh)")
        return {"choose": picks}

    if not args.from_cache:
        from byot_ray.algorithms import steps_per_iteration
        from byot_ray.config import load_config

        want = settings(args)
        cfg = load_config(_config_path(args.config), [f"env_steps_per_game={args.budget}", *args.extra])
        per_iter = steps_per_iteration(cfg)
        iters = math.ceil(args.budget / per_iter)
        print(f"[learning_minatar] budget {args.budget:,} steps/game -> {iters} iterations x {per_iter:,} "
              f"= {iters * per_iter:,} steps/game; methods {args.methods}, seeds {args.seeds}; "
              f"work folder {work}", flush=True)
        work.mkdir(parents=True, exist_ok=True)
        for seed in args.seeds:  # seed-major: an interrupted run still has whole seeds
            for method in args.methods:
                key = cache_key(method, seed, want)
                old = cache["entries"].get(key)
                if args.reproduce:
                    if old is None:
                        raise SystemExit(f"--reproduce: {key} is not a finished unit here or in {snapshot}")
                    check_method(old)  # its method still means what it ran as
                    print(f"[learning_minatar] {key}: training again to reproduce it", flush=True)
                    reproduce(args, cache, key, work, cache_path, snapshot)
                    continue
                if old is not None:
                    check_method(old)
                    print(f"[learning_minatar] {key}: cached ({old['wall_s']:.0f} s, "
                          f"finished {old['finished_at']})", flush=True)
                    continue
                print(f"[learning_minatar] {key}: training ({seed_role(seed)} seed)", flush=True)
                cache["entries"][key] = run_one(args, method, seed, work)
                if args.final_episodes:  # played now, so a snapshot never holds a unit that needs this run folder
                    play_final(cache["entries"][key], args.final_episodes)
                store_unit(args, cache, key, cache["entries"][key], cache_path, snapshot)
                print(f"[learning_minatar] {key}: done in {cache['entries'][key]['wall_s']:.0f} s", flush=True)
                try:  # the partial results so far, so a long run can be looked at
                    render(cache, args, command)
                except Exception as exc:  # noqa: BLE001 - the final render below surfaces it
                    print(f"[learning_minatar] could not render partial results yet: {exc!r}", flush=True)
    elif not cache_path.exists():
        raise SystemExit(f"--from-cache: {cache_path} does not exist")
    if args.final_episodes:
        reevaluate_finals(cache, args, cache_path, snapshot if args.write_snapshot else None)

    data = render(cache, args, command)
    for role in ("test", "dev"):
        if data[role]:
            print(f"\n{role} seeds {data[role]['seeds']}" + (" (settings were chosen on these)" if role == "dev" else ""))
            print_summary(data[role])
    if args.report:
        write_report(cache, args, Path(args.report))
    summary = data[data["reported"]]
    if args.markdown:
        print("\n" + markdown_table(summary))
        if summary.get("training_vs_experts"):
            print("\n" + training_table(summary))
        print("\n" + targets_markdown(data["targets"][data["reported"]]))
    if args.ledger_markdown:  # screens in the order they were ranked (stored experts), confirmations by the choice's
        from byot_ray.reporting.references import minatar_ppo_reference

        rows, second = data["ledger"], None
        if minatar_ppo_reference(_path(args.reference)) is not None:
            rows, second = ((ledger(cache), rows) if args.budget == SCREEN_BUDGET else (rows, ledger(cache)))
        print("\n" + ledger_table(rows, args.budget, args.config, second))
    if args.ablations_markdown:
        from byot_ray.reporting.ablations import markdown as ablations_markdown

        print("\n" + ablations_markdown(data.get("ablations", {}).get("rows", [])))
    if args.anchors_markdown:
        from byot_ray.reporting.references import minatar_ppo_reference

        # the experts and the reference beside the anchors (every method's raw scores are in the results table)
        print("\n" + anchors_table(summary, minatar_ppo_reference(_path(args.reference)), published_anchors()))
    print(f"[learning_minatar] wrote {_path(args.out)} and {_path(args.plot)}"
          + ("" if summary["complete"] else " (incomplete: some (method, seed) pairs are missing)"))
    return data


if __name__ == "__main__":
    main()
