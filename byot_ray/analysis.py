"""Read MLflow runs and draw the paper's figures (used by ``notebooks/analysis.ipynb``).

* :func:`learning_curves`: per game, the teachers' training return (training settings:
  episodic life, as the paper's Fig. 10 left axis) and the student's evaluation score
  (right axis) against env steps per game.
* :func:`aggregate_curve`: the student's IQM of the normalised score over env steps
  (paper Fig. 9 / Fig. 5a).
* :func:`results_table`: the last evaluation per game next to the paper's own numbers,
  in the layout of Tables VI/VII.
"""

from __future__ import annotations

import math

from byot_ray import paper_tables
from byot_ray.report import norm_name


def _client(tracking_uri: str):
    import mlflow

    return mlflow.tracking.MlflowClient(tracking_uri=tracking_uri)


def run_games(tracking_uri: str, run_id: str) -> list[str]:
    tags = _client(tracking_uri).get_run(run_id).data.tags
    return tags.get("games", "").split()


def history(tracking_uri: str, run_id: str, key: str) -> tuple[list[int], list[float]]:
    """``(steps, values)`` of one metric, in step order."""
    ms = sorted(_client(tracking_uri).get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp))
    return [m.step for m in ms], [m.value for m in ms]


def learning_curves(tracking_uri: str, run_id: str, games: list[str] | None = None, path: str | None = None):
    """Figure: one panel per game, teacher training return and student eval on two y-axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    games = games or run_games(tracking_uri, run_id)
    cols = min(5, len(games))
    rows = math.ceil(len(games) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.8 * rows), squeeze=False)
    for ax, game in zip(axes.flat, games):
        s, v = history(tracking_uri, run_id, f"train/return/{game}")
        ax.plot(s, v, color="tab:blue", label="teachers (train)")
        ax.set_title(game)
        ax.set_xlabel("env steps per game")
        ax.tick_params(axis="y", labelcolor="tab:blue")
        twin = ax.twinx()
        s, v = history(tracking_uri, run_id, f"eval/score/{game}")
        twin.plot(s, v, color="tab:red", marker="o", ms=3, label="student (eval)")
        twin.tick_params(axis="y", labelcolor="tab:red")
    for ax in list(axes.flat)[len(games):]:
        ax.axis("off")
    fig.legend(["teachers' training return", "student's evaluation score"], loc="lower center", ncol=2)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    if path:
        fig.savefig(path, dpi=110)
    return fig


def aggregate_curve(tracking_uri: str, run_id: str, norm: str | None = None, path: str | None = None):
    """Figure: the student's IQM (and median) of the normalised score over env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    games = run_games(tracking_uri, run_id)
    norm = norm or norm_name(games)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for stat in ("iqm", "median"):
        s, v = history(tracking_uri, run_id, f"eval/{norm}_{stat}")
        ax.plot(s, [100 * x for x in v], marker="o", ms=3, label=stat.upper())
    ax.set_xlabel("env steps per game")
    ax.set_ylabel(f"{norm.upper()} (%)")
    ax.legend()
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=110)
    return fig


def results_table(tracking_uri: str, run_id: str, column: str = "online_byot") -> str:
    """Markdown: our last evaluation score per game next to the paper's column (Atari)."""
    games = run_games(tracking_uri, run_id)
    run = _client(tracking_uri).get_run(run_id)
    ours = {g: run.data.metrics[f"eval/score/{g}"] for g in games if f"eval/score/{g}" in run.data.metrics}
    return paper_tables.paper_table_markdown(ours, column)
