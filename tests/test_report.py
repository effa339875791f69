"""The report (``python -m byot_ray.report``), the end-of-run report and the notebook,
against one real smoke run (module fixture) and a few runs written straight to MLflow."""

import csv
import json
import math
import os
import time
from pathlib import Path

import mlflow
import numpy as np
import pytest

from byot_ray.algorithms.loop import train
from byot_ray.config import ConfigError, load_config
from byot_ray.reporting import report, scoring
from conftest import sqlite_store, starts_ray

ROOT = Path(__file__).resolve().parent.parent
GAMES = ["breakout", "space_invaders"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
@starts_ray
def smoke(tmp_path_factory):
    """One real training run (MinAtar breakout + space_invaders), with its report on."""
    tmp = tmp_path_factory.mktemp("report")
    cfg = load_config(ROOT / "configs/smoke.yaml", [
        f"output_dir={tmp / 'runs'}", f"mlflow.tracking_uri={sqlite_store(tmp / 'mlflow.db')}",
        "runtime.num_cpus=2", f"games=[{', '.join(GAMES)}]"])
    out = train(cfg, progress=False)
    out["tmp"] = tmp
    return out


def _client(uri):
    return mlflow.tracking.MlflowClient(tracking_uri=uri)


def _fake_run(uri, experiment, games, algo, scores=None, name=None):
    """A run as byot_ray logs one (tags and last-evaluation metrics), without training."""
    client = _client(uri)
    exp = client.get_experiment_by_name(experiment)
    exp_id = exp.experiment_id if exp else client.create_experiment(experiment)
    run = client.create_run(exp_id, run_name=name or f"fake-{algo}-seed0/1",
                            tags={"games": " ".join(games), "algo": algo})
    for step, factor in ((256, 0.5), (512, 1.0)):
        for g, s in (scores or {}).items():
            client.log_metric(run.info.run_id, f"eval/score/{g}", s * factor, step=step)
    client.set_terminated(run.info.run_id)
    return run.info.run_id


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _check_files(folder):
    for name in report.REPORT_FILES:
        path = Path(folder) / name
        assert path.exists() and path.stat().st_size > 0, name
        if name.endswith(".png"):
            data = path.read_bytes()
            assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name  # a drawn figure, not blank


def test_training_run_writes_its_report_and_logs_it(smoke):
    assert smoke["report_dir"] == str(Path(smoke["run_dir"]) / "report")
    _check_files(smoke["report_dir"])
    logged = {a.path for a in _client(smoke["tracking_uri"]).list_artifacts(smoke["mlflow_run_id"], "report")}
    assert {f"report/{n}" for n in report.REPORT_FILES} <= logged


def test_report_command_table_equals_the_mlflow_metrics(smoke, tmp_path, capsys):
    uri, run_id = smoke["tracking_uri"], smoke["mlflow_run_id"]
    out = tmp_path / "rep"
    assert report.main(["--run-id", run_id, "--tracking-uri", uri, "--out", str(out)]) == 0
    assert str(out.resolve()) in capsys.readouterr().out
    _check_files(out)
    metrics = _client(uri).get_run(run_id).data.metrics
    rows = _read_csv(out / "per_game.csv")
    label = "config-byot-seed0"
    by_game = {r["game"]: r for r in rows}
    for g in GAMES:
        row = by_game[g]
        assert float(row[f"{label} score"]) == metrics[f"eval/score/{g}"]
        assert float(row[f"{label} ci_low"]) == metrics[f"eval/score_ci_low/{g}"]
        assert float(row[f"{label} ci_high"]) == metrics[f"eval/score_ci_high/{g}"]
        assert float(row[f"{label} ens"]) == metrics[f"eval/ens/{g}"]
        assert float(row["random"]) < float(row["PPO expert (ours)"])  # the ENS references
    for stat in ("iqm", "median", "mean", "capped_mean"):
        assert float(by_game[f"ENS {stat}"][f"{label} ens"]) == metrics[f"eval/ens_{stat}"]
    # the same numbers as the end-of-run results table
    for r in smoke["rows"]:
        assert float(by_game[r["game"]][f"{label} score"]) == r["eval_score"]
    md = (out / "per_game.md").read_text()
    for g in GAMES:
        assert f"| {g} | {metrics[f'eval/score/{g}']:,.1f} [" in md
        assert f"{100 * metrics[f'eval/ens/{g}']:.1f}%" in md
    assert f"| **ENS iqm** |  | {100 * metrics['eval/ens_iqm']:.1f}% |" in md


def test_runs_side_by_side_and_an_experiment(smoke, tmp_path):
    """Two runs of the smoke experiment (the real one and one written to MLflow) compare in
    one table and one set of figures; --experiment takes every run of it."""
    uri = smoke["tracking_uri"]
    other = _fake_run(uri, "byot_ray_smoke", GAMES, "pcgrad", {"breakout": 2.0, "space_invaders": 9.0})
    client = _client(uri)
    for g in GAMES:  # the normalised scores and aggregates, as the session logs them
        s = client.get_run(other).data.metrics[f"eval/score/{g}"]
        client.log_metric(other, f"eval/ens/{g}", scoring.normalizer(GAMES)(g, s), step=512)
    for stat in ("iqm", "median", "mean", "capped_mean"):
        client.log_metric(other, f"eval/ens_{stat}", 0.1, step=512)
    out = tmp_path / "both"
    paths = report.write_report(uri, [smoke["mlflow_run_id"], other], out, log_artifacts=False)
    assert set(paths) == set(report.REPORT_FILES)
    _check_files(out)
    header = list(_read_csv(out / "per_game.csv")[0])
    assert "config-byot-seed0 score" in header and "fake-pcgrad-seed0 score" in header
    rows = {r["game"]: r for r in _read_csv(out / "per_game.csv")}
    assert float(rows["breakout"]["fake-pcgrad-seed0 score"]) == 2.0
    exp_out = tmp_path / "exp"
    assert report.main(["--experiment", "byot_ray_smoke", "--tracking-uri", uri, "--out", str(exp_out),
                        "--no-log"]) == 0
    header = list(_read_csv(exp_out / "per_game.csv")[0])
    assert "config-byot-seed0 score" in header and "fake-pcgrad-seed0 score" in header


def _fails(capsys, argv, *words):
    assert report.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)
    return err


def test_bad_input_is_one_line_and_exit_code_2(smoke, tmp_path, capsys):
    uri = smoke["tracking_uri"]
    out = str(tmp_path / "bad")
    _fails(capsys, ["--run-id", "0123456789abcdef", "--tracking-uri", uri, "--out", out],
           "unknown run id", "0123456789abcdef")
    _client(uri).create_experiment("nothing_yet")
    _fails(capsys, ["--experiment", "nothing_yet", "--tracking-uri", uri, "--out", out], "nothing_yet", "no runs")
    _fails(capsys, ["--experiment", "no_such_experiment", "--tracking-uri", uri, "--out", out],
           "no_such_experiment")
    fresh = _fake_run(uri, "fresh", GAMES, "byot", scores=None, name="fresh-byot-seed0/1")
    _fails(capsys, ["--run-id", fresh, "--tracking-uri", uri, "--out", out], fresh, "no evaluation yet")
    _fails(capsys, ["--run-id", smoke["mlflow_run_id"], "--tracking-uri", f"sqlite:///{tmp_path / 'none.db'}",
                    "--out", out], "no MLflow store")
    atari = _fake_run(uri, "atari", ["Pong", "Breakout"], "byot", {"Pong": -20.0, "Breakout": 2.0})
    err = _fails(capsys, ["--run-id", smoke["mlflow_run_id"], "--run-id", atari, "--tracking-uri", uri,
                          "--out", out], "different suites")
    assert "minatar[breakout space_invaders]" in err and "atari[Pong Breakout]" in err
    assert not (tmp_path / "bad" / "per_game.csv").exists()


def test_normalised_scores_are_recomputed_with_one_reference(smoke, tmp_path, capsys):
    """A run logged its ENS against the reference of its day: the report recomputes every
    normalised score and aggregate from the raw scores, against the stored reference or
    against the mean of the expert runs given with --expert-run."""
    from byot_ray.reporting import metrics, references

    uri = smoke["tracking_uri"]
    scores = {"breakout": 3.0, "space_invaders": 20.0}
    old = _fake_run(uri, "renorm", GAMES, "byot", scores, name="old-byot-seed0/1")
    client = _client(uri)
    for g in GAMES:  # what an old run logged: ENS against some other expert reference
        client.log_metric(old, f"eval/ens/{g}", 0.123, step=512)
    client.log_metric(old, "eval/ens_iqm", 0.123, step=512)
    random = references.minatar_reference_scores("random")
    stored = references.minatar_expert(GAMES)[0]  # the fixed reference where it exists
    out = tmp_path / "stored"
    report.write_report(uri, [old], out, log_artifacts=False, reps=200)
    rows = {r["game"]: r for r in _read_csv(out / "per_game.csv")}
    want = {g: (scores[g] - random[g]) / (stored[g] - random[g]) for g in GAMES}
    for g in GAMES:
        assert float(rows[g]["old-byot-seed0 ens"]) == pytest.approx(want[g])
        assert float(rows[g]["PPO expert (ours)"]) == stored[g]
    assert float(rows["ENS iqm"]["old-byot-seed0 ens"]) == pytest.approx(metrics.aggregate(want)["iqm"])
    # two expert seeds at the same budget: the reference is their mean score per game
    e1 = _fake_run(uri, "renorm", GAMES, "ppo_experts", {"breakout": 4.0, "space_invaders": 30.0},
                   name="exp-ppo_experts-seed0/1")
    e2 = _fake_run(uri, "renorm", GAMES, "ppo_experts", {"breakout": 6.0, "space_invaders": 50.0},
                   name="exp-ppo_experts-seed1/1")
    out = tmp_path / "same_run_experts"
    assert report.main(["--run-id", old, "--expert-run", e1, "--expert-run", e2, "--tracking-uri", uri,
                        "--out", str(out), "--no-log"]) == 0
    rows = {r["game"]: r for r in _read_csv(out / "per_game.csv")}
    expert = {"breakout": 5.0, "space_invaders": 40.0}
    for g in GAMES:
        assert float(rows[g]["PPO expert (ours)"]) == expert[g]
        assert float(rows[g]["old-byot-seed0 ens"]) == pytest.approx(
            (scores[g] - random[g]) / (expert[g] - random[g]))
    assert "--expert-run" in (out / "per_game.md").read_text()
    # the aggregate curve, recomputed per evaluation step (the fake run has two)
    from byot_ray.reporting import analysis

    run = analysis.load_runs(uri, [old], expert_run_ids=[e1, e2])[0]
    steps, iqm = run.aggregate_history("iqm")
    assert steps == [256, 512] and iqm[1] == pytest.approx(run.aggregate("iqm"))
    fresh = _fake_run(uri, "renorm", GAMES, "ppo_experts", {"breakout": 4.0}, name="half-ppo_experts-seed0/1")
    _fails(capsys, ["--run-id", old, "--expert-run", fresh, "--tracking-uri", uri, "--out", str(out)],
           "space_invaders", fresh[:8])


def test_atari_table_has_the_paper_columns(smoke, tmp_path):
    """Atari: the paper's online BYOT, baselines, PPO expert, human and random columns."""
    from byot_ray.reporting import references

    uri = smoke["tracking_uri"]
    games = ["Breakout", "Pong"]
    run_id = _fake_run(uri, "atari_table", games, "byot", {"Breakout": 30.0, "Pong": -5.0})
    client = _client(uri)
    for g in games:
        client.log_metric(run_id, f"eval/hns/{g}", references.human_normalized(g, client.get_run(run_id)
                                                                              .data.metrics[f"eval/score/{g}"]), step=512)
    out = tmp_path / "atari"
    report.write_report(uri, [run_id], out, log_artifacts=False)
    rows = {r["game"]: r for r in _read_csv(out / "per_game.csv")}
    assert float(rows["Breakout"]["paper online_byot"]) == references.paper_scores("online_byot")["Breakout"]
    assert float(rows["Breakout"]["paper ppo_expert"]) == references.paper_scores("ppo_expert")["Breakout"]
    for col in ("paper pcgrad_a2c", "paper mt_impala", "paper offline_byot", "paper mgdt", "paper scaled_ql"):
        assert col in rows["Breakout"]
    assert (float(rows["Pong"]["human"]), float(rows["Pong"]["random"])) == references.human_random("Pong")
    assert rows["Pong"]["paper online_byot"] == "nan"  # Pong is not in the paper's Atari-40
    assert float(rows["Breakout"]["fake-byot-seed0 hns"]) == pytest.approx(references.human_normalized("Breakout", 30.0))
    md = (out / "per_game.md").read_text()
    assert "paper online_byot" in md and "| Breakout | 30.0 |" in md


def test_experiment_opens_on_model_training(smoke):
    from byot_ray.runtime.tracking import EXPERIMENT_KIND_TAG, ui_link

    exp = _client(smoke["tracking_uri"]).get_experiment_by_name("byot_ray_smoke")
    assert exp.tags[EXPERIMENT_KIND_TAG] == "custom_model_development"
    assert "eval/ens_iqm" in exp.tags["mlflow.note.content"]
    assert exp.tags["mlflow.experiment.primaryMetric.name"] == "eval/ens_iqm"
    assert ui_link("http://127.0.0.1:5000/", "7") == ("http://127.0.0.1:5000/#/experiments/7/runs?"
                                                     "viewStateShareKey=byot_ray&compareRunsMode=CHART"
                                                     "&workflowType=machine_learning")
    assert ui_link("http://127.0.0.1:5000", "7", charts=False) == \
        "http://127.0.0.1:5000/#/experiments/7/runs?viewStateShareKey=byot_ray&workflowType=machine_learning"


def test_saved_view_puts_normalised_scores_first(smoke):
    """The experiment's saved view (what the printed link opens) orders the charts sections
    eval (aggregates), eval/ens (per game), eval/score, ..., and holds every logged section."""
    from byot_ray.runtime.tracking import VIEW_NAME, VIEW_TAG, chart_section, view_state

    client = _client(smoke["tracking_uri"])
    view = json.loads(client.get_experiment_by_name("byot_ray_smoke").tags[VIEW_TAG])
    assert view["name"] == VIEW_NAME and view["updatedAt"] >= view["createdAt"]
    state = json.loads(view["state"])  # MLflow 3.18 reads it as JSON (or its compressed form)
    sections = [s["name"] for s in state["compareRunSections"]]
    logged = client.get_run(smoke["mlflow_run_id"]).data.metrics
    assert set(sections) == {chart_section(k) for k in logged}
    assert sections[:3] == ["eval", "eval/ens", "eval/score"]
    assert sections.index("distill/kl") > sections.index("train/return") > sections.index("eval/score_ci_high")
    assert sections[-1] == "perf" or sections[-1].startswith("perf/")
    assert state["isAccordionReordered"] is True  # else MLflow sorts the sections A-Z again
    assert [c["metricKey"] for c in state["compareRunCharts"]] == \
        ["eval/ens_iqm", "eval/ens_median", "eval/ens_mean", "eval/ens_capped_mean"]
    assert "metrics.`eval/ens_iqm`" in state["selectedColumns"]
    both = view_state({"distill/kl/Pong", "eval/hns_mean", "eval/hns_iqm", "eval/hns/Pong", "loss", "perf/eval_s"})
    assert [s["name"] for s in both["compareRunSections"]] == ["eval", "eval/hns", "distill/kl", "perf",
                                                               "Model metrics"]
    assert [c["metricKey"] for c in both["compareRunCharts"]] == ["eval/hns_iqm", "eval/hns_mean"]


def test_saved_view_merges_what_each_run_logs(tmp_path):
    """Runs of one experiment each add their sections to its view, keeping what other runs
    added meanwhile; an experiment has an (empty) view from its first run on, so the printed
    link always opens."""
    from byot_ray.runtime.tracking import VIEW_TAG, Tracker, placed, view_state

    cfg = load_config(ROOT / "configs/smoke.yaml", [f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}"])
    client = _client(cfg.mlflow.tracking_uri)

    def view():
        return json.loads(client.get_experiment_by_name(cfg.mlflow.experiment).tags[VIEW_TAG])

    first = Tracker(cfg)
    assert json.loads(view()["state"])["compareRunSections"] == []
    first.log_metrics({"distill/kl/Pong": 0.1, "perf/eval_s": 1.0}, step=1)
    first.finish()
    second = Tracker(cfg)
    second.log_metrics({"eval/hns_iqm": 0.5, "eval/hns/Pong": 0.5}, step=1)
    other = view()  # a run elsewhere adds ppo/ meanwhile
    other["state"] = json.dumps(view_state(placed({"ppo/loss", "eval/hns_iqm", "eval/hns/Pong", "distill/kl/Pong",
                                                   "perf/eval_s"})))
    client.set_experiment_tag(second.exp_id, VIEW_TAG, json.dumps(other))
    second.log_metrics({"train/return/Pong": 1.0, "distill/kl/Breakout": 0.2}, step=2)  # one new section
    second.finish()
    state = json.loads(view()["state"])
    assert [s["name"] for s in state["compareRunSections"]] == ["eval", "eval/hns", "train/return", "distill/kl",
                                                                 "ppo", "perf"]
    assert [c["metricKey"] for c in state["compareRunCharts"]] == ["eval/hns_iqm"]


def _summary(score, half):
    return {"score": score, "std": 2 * half, "ci_low": score - half, "ci_high": score + half}


def test_a_run_replayed_after_training_is_scored_by_its_replay(tmp_path):
    """Known answer: a run whose final policy was played again after training (the learning
    benchmark's --final-episodes replay, logged by ``log_final_evaluation``) is scored by the
    replay in the report's table and normalised scores, with the replay's interval; a run
    without one by its last evaluation. Logged again, the later replay wins."""
    from byot_ray.reporting import analysis

    uri = sqlite_store(tmp_path / "mlflow.db")
    last_eval = {"breakout": 4.0, "space_invaders": 10.0}
    plain = _fake_run(uri, "replay", GAMES, "byot", last_eval, name="plain-byot-seed0")
    replayed = _fake_run(uri, "replay", GAMES, "byot", last_eval, name="replayed-byot-seed0")
    final = {"episodes": 256, "per_game": {"breakout": _summary(6.0, 0.5), "space_invaders": _summary(12.0, 1.0)},
             "sampled": {"breakout": _summary(5.0, 0.5), "space_invaders": _summary(9.0, 1.0)}}
    analysis.log_final_evaluation(uri, replayed, final, 512)
    runs = analysis.load_runs(uri, [plain, replayed])
    a, b = runs
    assert a.scored_by == "eval" and {g: a.score(g) for g in GAMES} == last_eval
    assert b.scored_by == "final" and {g: b.score(g) for g in GAMES} == {"breakout": 6.0, "space_invaders": 12.0}
    assert b.score_ci("space_invaders") == (11.0, 13.0) and b.episodes is None
    assert b.metrics["final/episodes"] == 256 and b.metrics["final/sampled_score/space_invaders"] == 9.0
    norm = scoring.normalizer(GAMES)
    rows = {r["game"]: r for r in report.per_game_table(runs)}
    for g, want in (("breakout", 6.0), ("space_invaders", 12.0)):
        assert rows[g][f"{b.label} score"] == want and rows[g][f"{a.label} score"] == last_eval[g]
        assert rows[g][f"{b.label} ens"] == pytest.approx(norm(g, want))
    assert (rows["breakout"][f"{b.label} ci_low"], rows["breakout"][f"{b.label} ci_high"]) == (5.5, 6.5)
    assert "final policy played again for 256 games per game where it was, else its last evaluation" \
        in report.per_game_markdown(runs, report.per_game_table(runs))
    assert "each run's final policy played again for 256 games per game;" in report.per_game_markdown([b], report.per_game_table([b]))
    time.sleep(0.01)  # MLflow's latest value: the highest step, then the latest time
    analysis.log_final_evaluation(uri, replayed, {**final, "episodes": 512, "per_game": {
        "breakout": _summary(5.0, 0.25), "space_invaders": _summary(11.0, 0.5)}}, 512)
    again = analysis.load_run(uri, replayed)
    assert again.metrics["final/episodes"] == 512 and again.score("breakout") == 5.0


def test_report_switch_is_a_checked_config_key():
    cfg = load_config(ROOT / "configs/smoke.yaml", ["mlflow.report=false"])
    assert cfg.mlflow.report is False
    assert load_config(ROOT / "configs/smoke.yaml").mlflow.report is True
    with pytest.raises(ConfigError, match="mlflow.report"):
        load_config(ROOT / "configs/smoke.yaml", ["mlflow.report=sometimes"])


def test_notebook_executes_with_figures(smoke):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "notebooks" / "analysis.ipynb", as_version=4)
    env = {"MLFLOW_TRACKING_URI": smoke["tracking_uri"], "BYOT_RUN_IDS": smoke["mlflow_run_id"]}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernel inherits them
    try:
        nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    import base64

    images, markdown = [], []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            assert o.output_type != "error", o
            data = o.get("data", {})
            if "image/png" in data:
                images.append(base64.b64decode(data["image/png"]))
            if "text/markdown" in data:
                markdown.append(data["text/markdown"])
    kinds = [[(o.output_type, sorted(o.get("data", {}))) for o in c.get("outputs", [])] for c in nb.cells]
    assert len(images) == 5, kinds
    assert all(i.startswith(PNG_MAGIC) and len(i) > 10_000 for i in images)
    assert any("breakout" in m and "ENS" in m for m in markdown)


def test_episode_interval_known_answers():
    from byot_ray.reporting import metrics

    # every episode of a game scores the same: nothing to resample, the interval is the point
    p, lo, hi = metrics.episode_bootstrap_ci({"a": [0.5] * 4, "b": [1.5] * 7}, "mean", reps=200)
    assert p == lo == hi == 1.0
    # one game: the mean's percentile interval over episodes brackets the mean, within the range
    p, lo, hi = metrics.episode_bootstrap_ci({"a": [0.0, 1.0] * 50}, "mean", reps=4000)
    assert p == 0.5 and 0.38 < lo < 0.45 and 0.55 < hi < 0.62
    assert math.isclose(hi - p, p - lo, abs_tol=0.03)


def test_aggregate_estimates_per_run_and_per_method():
    """Per run: the logged aggregate with an interval over its episodes; two runs of one
    method also together: rliable's point on the [runs, games] matrix and its interval."""
    from byot_ray.reporting import analysis, metrics
    from byot_ray.reporting.scoring import normalizer

    norm = normalizer(GAMES)
    runs = []
    for k, (b, s) in enumerate(((1.0, 5.0), (3.0, 20.0))):
        episodes = {"breakout": [b - 0.5, b + 0.5], "space_invaders": [s - 1, s + 1]}
        m = {f"eval/score/{g}": sum(v) / 2 for g, v in episodes.items()}
        m.update({f"eval/ens/{g}": norm(g, m[f"eval/score/{g}"]) for g in GAMES})
        agg = metrics.aggregate({g: m[f"eval/ens/{g}"] for g in GAMES})
        m.update({f"eval/ens_{stat}": v for stat, v in agg.items()})
        runs.append(analysis.RunRecord("sqlite://", f"run{k}", f"byot-seed{k}/1", "byot", GAMES, m, {},
                                       episodes=episodes, label=f"byot-seed{k}", index_in_method=k))
    est = analysis.aggregate_estimates(runs, reps=500)
    assert [e["label"] for e in est] == ["byot-seed0", "byot-seed1", "byot (2 runs)"]
    for e, r in zip(est, runs):
        point, lo, hi = e["iqm"]
        assert point == r.metrics["eval/ens_iqm"] and lo <= point <= hi and lo < hi
    together = metrics.aggregate({g: [r.metrics[f"eval/ens/{g}"] for r in runs] for g in GAMES})
    for stat in metrics.AGGREGATES:
        point, lo, hi = est[2][stat]
        assert point == pytest.approx(together[stat]) and lo <= point <= hi
    fig = analysis.aggregates_figure(runs, reps=200)
    assert len(fig.axes) == 4
    # a variant of the same algo (another run name) is its own setting, not a third seed
    import dataclasses

    variant = dataclasses.replace(runs[0], run_id="run2", run_name="byot_nd300-seed0/1", label="byot_nd300-seed0")
    labels = [e["label"] for e in analysis.aggregate_estimates(runs + [variant], reps=100)]
    assert labels == ["byot-seed0", "byot-seed1", "byot_nd300-seed0", "byot (2 runs)"]
    # the learning benchmark's names: <method>-seed<k>-<settings digest>; one setting's seeds group
    bench = [dataclasses.replace(r, run_name=f"ablation_resnet-seed{100 + k}-df974871d5", label=f"r{k}")
             for k, r in enumerate(runs)]
    other = dataclasses.replace(runs[0], run_id="run3", run_name="ablation_resnet-seed100-0123456789", label="o")
    labels = [e["label"] for e in analysis.aggregate_estimates(bench + [other], reps=100)]
    assert labels == ["r0", "r1", "o", "ablation_resnet-df974871d5 (2 runs)"]


def test_settings_figure_known_answer():
    """The paper's Figures 7/8 for settings side by side: one bar per setting (a method's
    seeds, the learning benchmark's <method>-seed<k>-<digest> names grouped), its length the
    IQM over its runs, an interval only where it has several; one curve per setting, the mean
    over its runs of the IQM during training."""
    import dataclasses

    from byot_ray.reporting import analysis, metrics
    from byot_ray.reporting.scoring import normalizer

    norm = normalizer(GAMES)
    runs = []
    for name, factors in (("byot-seed{}-00aa11bb22", (0.2, 0.4)), ("ablation_resnet-seed{}-00aa11bb22", (0.1, 0.3)),
                          ("ablation_one_hot-seed{}-00aa11bb22", (0.5,))):
        for k, f in enumerate(factors):
            scores = {g: f * 10.0 + 0.5 for g in GAMES}
            r = analysis.RunRecord("sqlite://", f"{name}{k}", name.format(100 + k), "byot", GAMES,
                                   {f"eval/score/{g}": v for g, v in scores.items()}, {}, label=name.format(100 + k))
            for g in GAMES:  # two evaluations during training: half the score, then the score
                r._histories[f"eval/score/{g}"] = ([256, 512], [scores[g] / 2, scores[g]])
            runs.append(r)
    fig = analysis.settings_figure(runs, reps=200)
    bars, curves = fig.axes
    # one digest on every setting: said once, in the title, not on each label
    assert [t.get_text() for t in bars.get_yticklabels()] == [
        "byot (2 runs)", "ablation_resnet (2 runs)", "ablation_one_hot (1 run)"]
    assert fig.texts[0].get_text().endswith("configs of digest 00aa11bb22")
    groups = analysis.setting_groups(runs)
    want = [100 * metrics.aggregate({g: [r.normalised(g) for r in group] for g in GAMES})["iqm"]
            for group in groups.values()]
    assert [p.get_width() for p in bars.patches] == pytest.approx(want)
    assert sum(1 for c in bars.containers if type(c).__name__ == "ErrorbarContainer") == 2  # none for 1 run
    assert len(curves.lines) == 3
    for line, group in zip(curves.lines, groups.values()):
        mean = [np.mean([r.aggregate_history("iqm")[1][i] for r in group]) for i in range(2)]
        assert list(line.get_xdata()) == [256, 512] and list(line.get_ydata()) == pytest.approx([100 * m for m in mean])
    assert len({p.get_facecolor() for p in bars.patches}) == 3  # one algo: a colour per setting
    # digests that differ stay on the labels, which are then the only thing telling the settings apart
    runs[-1] = dataclasses.replace(runs[-1], run_name="ablation_one_hot-seed100-0123456789")
    labels = [t.get_text() for t in analysis.settings_figure(runs, reps=200).axes[0].get_yticklabels()]
    assert labels[0] == "byot-00aa11bb22 (2 runs)" and labels[2] == "ablation_one_hot-0123456789 (1 run)"


def test_a_sqlite_store_keeps_its_artifacts_beside_it(tmp_path, monkeypatch):
    """Named through $MLFLOW_TRACKING_URI and started from another folder, the store's
    experiment still puts its artifacts next to the database, not in ./mlruns."""
    from byot_ray.runtime.tracking import Tracker

    store = tmp_path / "store"
    store.mkdir()
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{store / 'mlflow.db'}")
    tracker = Tracker(load_config(ROOT / "configs/smoke.yaml", ["mlflow.experiment=beside"]))
    tracker.finish()
    exp = _client(f"sqlite:///{store / 'mlflow.db'}").get_experiment_by_name("beside")
    assert exp.artifact_location == (store / "artifacts").as_uri()
    assert not (elsewhere / "mlruns").exists()


def test_analysis_draws_the_papers_figures_from_mlflow(smoke, tmp_path):
    from byot_ray.reporting import analysis

    uri, run = smoke["tracking_uri"], smoke["mlflow_run_id"]
    assert analysis.run_games(uri, run) == GAMES
    analysis.learning_curves(uri, run, path=str(tmp_path / "curves.png"))
    analysis.aggregate_curve(uri, run, path=str(tmp_path / "iqm.png"))
    for name in ("curves.png", "iqm.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG_MAGIC
    steps, values = analysis.history(uri, run, "eval/ens_iqm")
    assert steps == [256, 512] and len(values) == 2
