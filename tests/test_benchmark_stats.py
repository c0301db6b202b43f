"""``benchmarks/_runs.rho_interval``, the interval behind tau_behaviour's per-seed verdicts: it
must be narrow where the episodes pin the order of the mean costs and wide where they do not."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _runs import rho_interval

TAUS = np.array([10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0])


def _episodes(spread: float, episodes: int, seed: int) -> list[list[float]]:
    """Episodic costs whose true mean is 0.8 τ, each drawn around it with ``spread``."""
    rng = np.random.default_rng(seed)
    return [list(np.maximum(0.0, 0.8 * t + spread * rng.standard_normal(episodes))) for t in TAUS]


def test_quiet_episodes_give_an_interval_above_the_target():
    low, high = rho_interval(TAUS, _episodes(spread=2.0, episodes=20, seed=0))
    assert 0.9 <= low <= high <= 1.0


def test_heavy_tailed_episodes_give_an_interval_that_decides_nothing():
    # the spread seen on PointGoal (an episode's cost std about 20, 1–2 × its mean) at 10
    # episodes per τ: the true order is perfect (ρ = 1), and the interval can neither confirm
    # nor refute ρ ≥ 0.8
    low, high = rho_interval(TAUS, _episodes(spread=20.0, episodes=10, seed=0))
    assert low < 0.8 <= high


def test_more_episodes_narrow_the_interval():
    widths = []
    for episodes in (10, 160):
        low, high = rho_interval(TAUS, _episodes(spread=20.0, episodes=episodes, seed=1))
        widths.append(high - low)
    assert widths[1] < widths[0] / 2


def test_the_interval_repeats():
    costs = _episodes(spread=10.0, episodes=10, seed=2)
    assert rho_interval(TAUS, costs) == rho_interval(TAUS, costs)


def test_an_ideal_tracker_passes_only_with_enough_episodes():
    from tau_measurement import pass_rate

    assert pass_rate(cv=0.1, episodes=10) > 0.99
    assert pass_rate(cv=1.4, episodes=10) < 0.6 < pass_rate(cv=1.4, episodes=100)


def test_no_cost_anywhere_has_no_interval():
    low, high = rho_interval(TAUS, [[0.0] * 5 for _ in TAUS])
    assert np.isnan(low) and np.isnan(high)


def test_constraint_table_counts_training_tasks_and_ood_thresholds():
    """tau_behaviour's issue-#11 table: pairs within τ + η on the runs' own training tasks and
    on the grid's OOD τ, and cost(10) / cost(25), from the evaluations' rows."""
    import argparse

    from tau_behaviour import _constraint_lines, _summary, _train_summary

    def rows(taus, costs):
        return {"rows": [{"threshold": t, "cost_mean": c, "return_mean": 1.0, "costs": [c, c]}
                         for t, c in zip(taus, costs, strict=True)]}

    # seed 0 keeps every τ of the grid but τ = 10 (cost 20) and 2 of 3 training tasks;
    # seed 1 spends 30 everywhere: only τ ≥ 30 of the grid, none of its training tasks
    grid = {0: rows(TAUS, [20.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0]),
            1: rows(TAUS, [30.0] * 7)}
    own = {0: rows([20.0, 25.0, 28.0], [21.0, 30.0, 20.0]), 1: rows([22.0, 24.0], [30.0, 30.0])}
    key = {s: ("mcrpo", "lagrangian", s, "deterministic") for s in (0, 1)}
    summaries = {key[s]: _summary(grid[s], 2.0) for s in (0, 1)}
    train = {key[s]: _train_summary(own[s], 2.0) for s in (0, 1)}
    line = _constraint_lines(argparse.Namespace(train_episodes=50), summaries, train,
                             ["deterministic"])[-1]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[3:5] == ["2 / 5", "2 / 0"]  # training tasks kept, per seed
    assert cells[5] == "+2.4 / +8.0"  # mean / worst cost − τ over the 5 pairs
    assert cells[6] == "5 / 8"  # OOD τ 10, 15, 35, 40: seed 0 keeps 3, seed 1 keeps 35 and 40
    assert cells[7] == f"{7 / 13:.0%}"
    assert cells[8] == "0.80 / 1.00"


def test_a_policy_that_spends_nothing_at_tau_25_has_no_cost_ratio():
    """cost(10) / cost(25) of a policy with no cost at τ = 25 is '–', not 'nan' (nor a
    divide warning): a COSTAR Swimmer run spent 0.0 at every τ."""
    import argparse
    import warnings

    from tau_behaviour import _constraint_lines, _summary, _train_summary

    def rows(taus, costs):
        return {"rows": [{"threshold": t, "cost_mean": c, "return_mean": 1.0, "costs": [c, c]}
                         for t, c in zip(taus, costs, strict=True)]}

    key = ("mcrpo", "task", 0, "deterministic")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        summaries = {key: _summary(rows(TAUS, [0.0] * 7), 2.0)}
    train = {key: _train_summary(rows([20.0], [0.0]), 2.0)}
    line = _constraint_lines(argparse.Namespace(train_episodes=50), summaries, train,
                             ["deterministic"])[-1]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[8] == "–"
