"""Greedy against sampled evaluation of finished MinAtar students and their experts.

    python benchmarks/greedy_gap.py                                   # learning benchmark, 1M
    python benchmarks/greedy_gap.py --offline ~/.cache/byot_ray/offline_minatar --sizes 100000

The paper evaluates with greedy actions (Appendix B), and so do we. A distilled student
matches its teachers' action *distribution* (KL ~0.0015 on MinAtar), but greedy play takes
the argmax, and where the teacher's top two actions are near-ties a tiny KL can flip it.
This script plays every finished unit twice by the same protocol (``byot_ray.learning.evaluation``,
the run's own evaluation seeds, ``--episodes`` whole games per game): greedy, and sampling
from the policy. If the student trails its experts greedily but not when both sample, the
gap is the greedy argmax, not what the student learned. Reads:

* ``--learning-work`` (``benchmarks/learning_minatar.py``'s folder): the final student of
  each ``--methods`` unit and the ``ppo_experts`` of the same seeds; ENS against the
  experts' mean over seeds *in the same mode*, and its IQM over games and seeds;
* ``--offline`` (``benchmarks/offline_minatar.py`` work folders): each finished
  ``offline_pd`` student of ``--sizes`` and its dataset's experts: recovery per mode.

Writes ``--out`` (JSON) with the command and the machine. A unit already in ``--out`` (same
``--episodes``) is not played again, and one whose run folder is not on this machine (the
work folders do not travel; ``--out`` is committed) is kept as played there, so a re-run on
a fresh machine adds the new units to the old ones. An ``--out`` played for another
``--episodes`` is refused, not overwritten.
"""

from __future__ import annotations

import argparse
import glob
import json
import shlex
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.files import write_json  # noqa: E402
from byot_ray.hostinfo import machine_summary as machine  # noqa: E402
MODES = ("greedy", "sampled")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--learning-work", default=str(Path.home() / ".cache/byot_ray/learning_minatar"))
    p.add_argument("--learning-setting", metavar="DIGEST",
                   help="the learning benchmark's setting to play (the digest its run folders end with); "
                        "needed only where this machine has runs of several settings")
    p.add_argument("--methods", nargs="*", default=["byot_nd300_keep_adam", "byot_nd300", "pcgrad", "multitask_ppo"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--offline", nargs="*", default=[], help="offline_minatar.py work folders")
    p.add_argument("--sizes", type=int, nargs="+", default=[100_000])
    p.add_argument("--episodes", type=int, default=256, help="whole games per game and mode")
    p.add_argument("--agreement-steps", type=int, default=200,
                   help="offline students: vector steps of play whose states measure how often the student's "
                        "greedy action is the expert's (0: off)")
    p.add_argument("--out", default=str(ROOT / "benchmarks/results/greedy_gap.json"))
    return p.parse_args(argv)


def _done_run(pattern: str, optional: bool = False) -> Path | None:
    done = sorted(glob.glob(pattern))
    if not done:
        if optional:
            return None
        raise SystemExit(f"no finished run matches {pattern}")
    return Path(done[-1]).parent


def _learning_run(runs: Path, method: str, seed: int, setting: str | None, optional: bool) -> Path | None:
    """The finished learning-benchmark run of (method, seed): its folder is
    ``<method>-seed<seed>-<setting>`` (or ``<method>-seed<seed>`` from before settings had
    names); with several settings on this machine, ``--learning-setting`` says which."""
    names = [f"{method}-seed{seed}-{setting}"] if setting else [f"{method}-seed{seed}", f"{method}-seed{seed}-*"]
    done = [d for n in names for d in glob.glob(str(runs / n / "*" / "DONE"))]
    folders = sorted({Path(d).parent.parent.name for d in done})
    if len(folders) > 1:
        raise SystemExit(f"{method} seed {seed}: finished runs of {len(folders)} settings here ({folders}); "
                         "pass --learning-setting with the one to play")
    return _done_run(str(runs / (folders[0] if folders else names[0]) / "*" / "DONE"), optional=optional)


def play(cfg, games, policies, seed: int, episodes: int) -> dict:
    """{game: {mode: score summary}}: each game played greedily and sampling, on the
    evaluation seeds of run seed ``seed``."""
    from byot_ray.learning.evaluation import evaluate_games

    by_mode = {m: evaluate_games(cfg, games, policies, seed, episodes, greedy=(m == "greedy")) for m in MODES}
    return {g: {m: by_mode[m][g] for m in MODES} for g in games}


def _mean(xs) -> float:
    xs = list(xs)
    return sum(xs) / len(xs)


def _previous(args) -> dict:
    """The units a previous run of this command already played (same --out, same
    --episodes), so a re-run with more units plays only the new ones. An --out played
    with another --episodes, or unreadable, is refused: it holds units of other sessions'
    machines that a re-run cannot play again, and writing over it would lose them."""
    path = Path(args.out)
    if not path.exists():
        return {}
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise SystemExit(f"--out {path}: not a readable result ({e}); move it away or pass another --out")
    if old.get("episodes") != args.episodes:
        raise SystemExit(f"--out {path} holds units played for {old.get('episodes')} games per game, not "
                         f"--episodes {args.episodes}; pass another --out (it would be overwritten)")
    return old


def learning_part(args, previous: dict) -> dict:
    from byot_ray.learning.evaluation import run_policies
    from byot_ray.reporting.metrics import aggregate_with_ci
    from byot_ray.reporting.references import minatar_reference_scores

    runs = Path(args.learning_work) / "runs"
    played: dict[str, dict[int, dict]] = {}
    run_dirs: dict[str, dict[str, str]] = {m: dict(d) for m, d in previous.get("learning", {}).get("run_dirs", {}).items()}
    old = previous.get("learning", {})
    for method in dict.fromkeys(["ppo_experts", *args.methods]):  # the experts once
        for seed in args.seeds:
            t = time.perf_counter()
            was_played = str(seed) in old.get("played", {}).get(method, {})
            run_dir = _learning_run(runs, method, seed, args.learning_setting, optional=was_played)
            if run_dir is None or str(run_dir) == old.get("run_dirs", {}).get(method, {}).get(str(seed)):
                played.setdefault(method, {})[seed] = old["played"][method][str(seed)]
                if run_dir is None:
                    print(f"[greedy_gap] {method} seed {seed}: kept from {args.out} (its run is not on this machine)",
                          flush=True)
                continue
            cfg, games, policies = run_policies(run_dir)
            played.setdefault(method, {})[seed] = play(cfg, games, policies, seed, args.episodes)
            run_dirs.setdefault(method, {})[str(seed)] = str(run_dir)
            print(f"[greedy_gap] {method} seed {seed}: " + ", ".join(
                f"{g} {v['greedy']['score']:.2f}/{v['sampled']['score']:.2f}" for g, v in played[method][seed].items())
                + f" (greedy/sampled, {time.perf_counter() - t:.0f} s)", flush=True)
    games = list(played["ppo_experts"][args.seeds[0]])
    random = minatar_reference_scores("random")
    summary = {}
    for mode in MODES:
        expert = {g: _mean(played["ppo_experts"][s][g][mode]["score"] for s in args.seeds) for g in games}
        normal = [g for g in games if expert[g] > random[g]]  # ENS is undefined where experts are not above random
        per_method = {}
        for method, by_seed in played.items():
            ens = {g: [(by_seed[s][g][mode]["score"] - random[g]) / (expert[g] - random[g]) for s in args.seeds]
                   for g in normal}
            per_method[method] = {
                "per_game": {g: _mean(by_seed[s][g][mode]["score"] for s in args.seeds) for g in games},
                "per_game_ens": {g: _mean(v) for g, v in ens.items()}}
            if ens:
                agg = aggregate_with_ci(ens)
                per_method[method].update({"iqm_ens": agg["iqm"]["point"], "iqm_ens_ci": agg["iqm"]["ci"],
                                           "mean_ens": agg["mean"]["point"]})
        summary[mode] = {"expert_reference": expert, "methods": per_method,
                         "games_without_ens": [g for g in games if g not in normal]}
    return {"played": {m: {str(s): v for s, v in d.items()} for m, d in played.items()}, "run_dirs": run_dirs,
            "summary": summary,
            "random_reference": {g: random[g] for g in games}}


def agreement(cfg, games, student: dict, experts: dict, steps: int) -> dict:
    """{states: {game: share}}: how often the student's most likely action is the expert's,
    on the states of the expert's greedy play, its sampled play (what the dataset holds) and
    the student's own greedy play (evaluation settings, the experts' evaluation seeds)."""
    import torch

    from byot_ray.envs import make_vec_env, settings_for
    from byot_ray.learning.evaluation import visited_states
    from byot_ray.seeding import eval_seed

    plays = {"expert_greedy": (experts, True), "expert_sampled": (experts, False), "student_greedy": (student, True)}
    out = {k: {} for k in plays}
    for gid, g in enumerate(games):
        for name, (who, greedy) in plays.items():
            with make_vec_env(g, cfg.envs.eval_num_envs, settings_for(cfg, g, train=False),
                              seed=eval_seed(0, gid)) as env:
                states = visited_states(who[g], env, steps, game_id=gid, greedy=greedy)
            ids = torch.full((len(states),), gid, dtype=torch.long)
            with torch.no_grad():
                same = student[g](states, ids)[0].argmax(-1) == experts[g](states, ids)[0].argmax(-1)
            out[name][g] = float(same.float().mean())
    return out


def offline_part(args, previous: dict) -> dict:
    from byot_ray.dataset import ExpertDataset
    from byot_ray.learning.evaluation import expert_policies, run_policies

    out = dict(previous.get("offline", {}))  # units played where their work folders were
    for work in args.offline:
        work = Path(work).expanduser()
        units = json.loads((work / "units.json").read_text())
        for key, unit in sorted(units.items()):
            r = unit["result"]
            if r["size"] not in args.sizes:
                continue
            run_dir = _done_run(str(work / "runs" / f"offline_pd-n{r['size']}-seed{r['seed']}" / "*" / "DONE"))
            name = f"{work.name}/{key}"
            cfg, games, student = run_policies(run_dir)
            experts = expert_policies(cfg, games, Path(json.loads(unit["setting"])["experts"]))
            t = time.perf_counter()
            done = out.get(name, {})
            if done.get("run_dir") == str(run_dir):
                out[name] = done
            else:
                s = play(cfg, games, student, r["seed"], args.episodes)
                e = play(cfg, games, experts, 0, args.episodes)  # as the dataset's manifest
                rec = {m: {g: s[g][m]["score"] / e[g][m]["score"] if e[g][m]["score"] > 0 else None for g in games}
                       for m in MODES}
                out[name] = {"run_dir": str(run_dir), "overrides": json.loads(unit["setting"])["overrides"],
                             "distill_temperature": cfg.distill.temperature,
                             "dataset": str(ExpertDataset(cfg.offline_pd.dataset).root),
                             "student": s, "expert": e, "recovery": rec,
                             "mean_recovery": {m: _mean(v for v in rec[m].values() if v is not None) for m in MODES}}
            if args.agreement_steps and out[name].get("agreement_steps") != args.agreement_steps:
                out[name]["greedy_agreement"] = agreement(cfg, games, student, experts, args.agreement_steps)
                out[name]["agreement_steps"] = args.agreement_steps
            print(f"[greedy_gap] {name}: mean recovery greedy {out[name]['mean_recovery']['greedy']:.1%}, "
                  f"sampled {out[name]['mean_recovery']['sampled']:.1%} ({time.perf_counter() - t:.0f} s)", flush=True)
    return out


def main(argv=None) -> dict:
    import torch

    args = parse_args(argv)
    torch.set_num_threads(1)
    t = time.perf_counter()
    result = {"episodes": args.episodes, "seeds": args.seeds}
    previous = _previous(args)
    if args.methods:
        result["learning"] = learning_part(args, previous)
    if args.offline or previous.get("offline"):
        result["offline"] = offline_part(args, previous)
    command = "python benchmarks/greedy_gap.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    earlier = [*previous.get("earlier_commands", []), *([previous["command"]] if previous.get("command") else [])]
    result.update({"command": command, "earlier_commands": [c for c in earlier if c != command],
                   "machine": machine(), "wall_s": round(time.perf_counter() - t, 1)})
    write_json(args.out, result, indent=1)
    for mode, s in result.get("learning", {}).get("summary", {}).items():
        for m, r in s["methods"].items():
            if "iqm_ens" in r:
                print(f"[greedy_gap] {mode:7s} {m:22s} IQM ENS {r['iqm_ens']:.1%} "
                      f"[{r['iqm_ens_ci'][0]:.1%}, {r['iqm_ens_ci'][1]:.1%}]", flush=True)
    return result


if __name__ == "__main__":
    main()
