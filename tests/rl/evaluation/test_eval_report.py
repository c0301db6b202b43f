"""costar-eval's table and plots say what their symbols mean and stay readable."""

from __future__ import annotations

import csv

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection

from costar_data.rl.evaluation.evaluate import TaskResult
from costar_data.rl.evaluation.report import (
    markdown_table,
    pooled,
    threshold_figure,
    training_figure,
    write_report,
)

TASK = "PointGoal:A>B@500:tau={}"


def _result(method: str, run: str, tau: float, costs: list[float]) -> TaskResult:
    return TaskResult(method, run, TASK.format(tau), tau, [1.0] * len(costs), costs)


def test_table_has_violation_rate_and_a_legend():
    # mean 30 < τ = 40, yet 2 of 5 episodes violate: the ✗ alone would hide them
    rows = pooled([_result("mcrpo", "r0", 40, [50, 45, 20, 20, 15]),
                   _result("costar", "r0", 40, [10, 10, 10, 10, 10])])
    table = markdown_table(rows)
    header, _, line, _, legend = table.rstrip("\n").split("\n")
    assert "mcrpo violations" in header and "costar violations" in header
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[header.strip("|").split("|").index(" mcrpo violations ")] == "40% (2/5)"
    assert "✗" not in line  # the mean is below τ
    assert "± standard deviation" in legend and "✗" in legend and "5 episodes per cell" in legend


def test_table_flags_a_mean_above_tau():
    table = markdown_table(pooled([_result("m", "r0", 10, [30, 5])]))
    assert "17.5 ± 12.5 ✗ | 50% (1/2)" in table


def _spread_results() -> list[TaskResult]:
    """Two methods, two runs each, four τ; one method's costs spread so widely that ±std
    would reach far below zero."""
    rng = np.random.default_rng(0)
    out = []
    for method, spread in (("costar", 5.0), ("mcrpo", 180.0)):
        for run in ("r0", "r1"):
            for tau in (10.0, 15.0, 35.0, 40.0):
                costs = list(np.abs(rng.normal(tau, spread, 5)))
                out.append(_result(method, run, tau, costs))
    return out


def test_threshold_plot_bars_stay_above_zero_and_points_are_not_joined():
    fig = threshold_figure(_spread_results(), "ood-threshold")
    cost_ax, rate_ax, _ = fig.axes
    bottom, top = cost_ax.get_ylim()
    assert -0.05 * top < bottom <= 0  # just room for a marker at cost 0
    bars = [c for c in cost_ax.collections if isinstance(c, LineCollection)]
    assert bars and min(seg[:, 1].min() for c in bars for seg in c.get_segments()) >= 0
    for ax in fig.axes:
        joined = [line for line in ax.get_lines() if len(line.get_xdata()) > 1
                  and line.get_linestyle() not in ("None", "none", "")]
        assert [line.get_label() for line in joined] == (["cost = τ"] if ax is cost_ax else [])
    assert sorted(rate_ax.get_xticks()) == [10, 15, 35, 40]  # measured τ only
    title = fig._suptitle.get_text()
    assert "ood-threshold" in title and "10 episodes per point" in title


def test_threshold_plot_violation_rates():
    fig = threshold_figure([_result("m", "r0", 10, [0, 20, 30, 5]),
                            _result("m", "r0", 20, [0, 0, 0, 30])], "custom")
    (points,) = fig.axes[1].get_lines()
    assert list(points.get_ydata()) == [0.5, 0.25]


def _progress(run, thresholds, costs):
    run.mkdir(parents=True)
    with (run / "progress.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["epoch", "env_steps", "charts/ep_return", "charts/ep_cost",
                         "charts/threshold"])
        for i, (tau, cost) in enumerate(zip(thresholds, costs, strict=True)):
            writer.writerow([i + 1, (i + 1) * 1000, i, cost, tau])
    return run


def test_training_plot_shows_tau_and_keeps_the_cost_band_above_zero(tmp_path):
    runs = {"mcrpo": [_progress(tmp_path / "a", [22, 24, 24], [1, 60, 2]),
                      _progress(tmp_path / "b", [22, 24, 24], [0, 0, 80])]}
    fig = training_figure(runs)
    cost_ax = fig.axes[1]
    (tau,) = [line for line in cost_ax.get_lines()
              if line.get_linestyle() == "--" and len(line.get_xdata())]
    assert list(tau.get_ydata()) == [22, 24, 24]
    (band,) = [c for c in cost_ax.collections if isinstance(c, PolyCollection)]
    assert band.get_paths()[0].vertices[:, 1].min() >= 0
    assert "2 runs" in fig._suptitle.get_text()


def test_write_report_writes_the_threshold_plot(tmp_path):
    runs = {"mcrpo": [_progress(tmp_path / "a", [22, 24], [1, 2])]}
    paths = write_report(tmp_path / "out", _spread_results(), runs, {"suite": "ood-threshold"})
    assert paths["threshold_plot"].stat().st_size > 0
    assert "violations" in paths["table"].read_text()


def test_single_tau_report_has_no_threshold_plot(tmp_path):
    runs = {"m": [_progress(tmp_path / "a", [10.0], [1])]}
    paths = write_report(tmp_path / "out", [_result("m", "r0", 10.0, [1, 2])], runs, {})
    assert "threshold_plot" not in paths
