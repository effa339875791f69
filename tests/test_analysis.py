"""byot_ray.reporting.analysis' plain helpers for results kept outside MLflow (a benchmark's cache):
known answers, no MLflow store."""

import math

import pytest

from byot_ray.reporting import analysis

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_last_value_per_step_keeps_the_latest_logged_value():
    """A resumed run logs a redone step again: the later value wins, in step order."""
    points = [(512, 3.0, 20), (256, 1.0, 10), (256, 2.0, 30), (768, 4.0, 40)]
    assert analysis.last_value_per_step(points) == [[256, 2.0], [512, 3.0], [768, 4.0]]
    assert analysis.last_value_per_step([]) == []


def test_seed_band_is_mean_min_max_at_the_steps_every_run_logged():
    runs = [[[1, 1.0], [2, 4.0], [3, 9.0]], [[1, 3.0], [2, 2.0]]]
    assert analysis.seed_band(runs) == {"steps": [1, 2], "mean": [2.0, 3.0], "min": [1.0, 2.0], "max": [3.0, 4.0]}
    empty = {"steps": [], "mean": [], "min": [], "max": []}
    assert analysis.seed_band([]) == empty and analysis.seed_band([[[1, 1.0]], []]) == empty


def test_mean_over_runs():
    runs = [{"a": 1.0, "b": 10.0}, {"a": 2.0, "b": 20.0}, {"a": 6.0, "b": 0.0}]
    assert analysis.mean_over_runs(runs, ["a", "b"]) == {"a": 3.0, "b": 10.0}
    assert math.isnan(analysis.mean_over_runs([], ["a"])["a"])


def test_expert_reference_falls_back_per_game_where_the_experts_are_not_above_random():
    random, stored = {"a": 1.0, "b": 1.0, "c": 1.0}, {"a": 5.0, "b": 6.0}
    expert, kind, fallback = analysis.expert_reference({"a": 3.0, "b": 0.5, "c": 0.5}, random, stored)
    assert expert == {"a": 3.0, "b": 6.0, "c": 0.5}  # c: no stored expert, keeps its own
    assert kind == "same_run" and fallback == ["b"]
    expert, kind, fallback = analysis.expert_reference({"a": 1.0, "b": 0.0}, random, stored)
    assert expert == stored and kind == "stored" and fallback == ["a", "b"]  # not experts yet


def test_markdown_table():
    table = analysis.markdown_table(["method", "IQM", "wall"], [["byot", "91.9%", "3 min"], ["random", "0%", ""]])
    assert table.splitlines() == ["| method | IQM | wall |", "|---|---|---|",
                                  "| byot | 91.9% | 3 min |", "| random | 0% | |"]


@pytest.mark.parametrize("games", [["a", "b", "c"], ["a", "b", "c", "d"]])  # a free legend slot, and none
def test_bars_and_curves_figure_draws_every_method_and_game(tmp_path, games):
    band = analysis.seed_band([[[256, 1.0], [512, 2.0]], [[256, 2.0], [512, 4.0]]])
    methods = [analysis.MethodBars("BYOT", "tab:blue", 0.9, (0.8, 1.0), {g: band for g in games}),
               analysis.MethodBars("experts", "tab:gray", 1.0, (1.0, 1.0), {g: band for g in games[1:]})]
    path = tmp_path / "sub" / "fig.png"
    fig = analysis.bars_and_curves_figure(methods, games, {g: 0.5 for g in games}, {g: 3.0 for g in games},
                                          "title", "IQM ENS", path)
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert len(fig.axes) == 1 + len(games) + (len(games) < 4)  # bars, one panel per game, the legend slot
    bars = fig.axes[0]
    assert [t.get_text() for t in bars.get_xticklabels()] == ["BYOT", "experts"]
    assert [p.get_height() for p in bars.patches] == pytest.approx([0.9, 1.0])
    assert len(fig.axes[1].lines) == 1 + 2  # game a: BYOT's curve only, then random and expert
    import matplotlib.pyplot as plt

    plt.close(fig)
