"""z_pca.png: τ as a colour scale, the constraint as marker shape, a legend of constraints."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

import costar_data.encoder.report as report
from costar_data.encoder.evaluate import EvalResult

IDS = ["PointGoal:A>B@500:tau=20.2", "PointGoal:A>B@500:tau=29.1", "PointGoal:A>B@0:tau=30",
       "PointGoal:B>A@300:tau=30"]


def _result(n_tasks: int) -> EvalResult:
    rng = np.random.default_rng(0)
    task = np.repeat(np.arange(n_tasks), 10)
    z = rng.normal(size=(n_tasks, 4))[task] + 0.1 * rng.normal(size=(len(task), 4))
    return EvalResult(1.0, 1 / n_tasks, 0.1, 1.0, np.log(n_tasks), len(task), 0, 1.0, 1.0,
                      z, task, task)


def _drawn(monkeypatch, tmp_path, ids: list[str]) -> Figure:
    figures: list[Figure] = []

    class Recorded(Figure):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            figures.append(self)

    monkeypatch.setattr(report, "Figure", Recorded)
    report.plot_projection(tmp_path / "z_pca.png", _result(len(ids)), ids)
    assert (tmp_path / "z_pca.png").stat().st_size > 0
    return figures[0]


def test_colour_follows_tau_and_the_legend_names_constraints(monkeypatch, tmp_path):
    fig = _drawn(monkeypatch, tmp_path, IDS)
    ax, colour_bar = fig.axes
    assert colour_bar.get_ylabel() == "threshold τ"
    assert colour_bar.get_ylim() == (20.2, 30.0)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["A>B@500", "A>B@0", "B>A@300"]  # one short entry per schedule
    points = ax.collections[:len(IDS)]
    colours = [tuple(p.get_facecolor()[0]) for p in points]
    assert colours[0] != colours[1] and colours[2] == colours[3]  # same τ, same colour
    shapes = [p.get_paths()[0].vertices.tobytes() for p in points]
    assert shapes[0] == shapes[1] and len({shapes[0], shapes[2], shapes[3]}) == 3
    assert "PointGoal" in ax.get_title() and "4 tasks" in ax.get_title()


def test_one_tau_needs_no_colour_bar(monkeypatch, tmp_path):
    fig = _drawn(monkeypatch, tmp_path, ["CarGoal:A:tau=25", "CarGoal:B:tau=25"])
    assert len(fig.axes) == 1
