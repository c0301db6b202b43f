"""``benchmarks/curves.py``: runs of different lengths compared over the same first epochs."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import curves

COLUMNS = ("epoch", "env_steps", "charts/ep_return", "charts/ep_cost", "charts/threshold",
           "charts/violating_tasks", "charts/violation_rate", "charts/lagrange_multiplier")


def _run(path: Path, returns: list[float]) -> Path:
    path.mkdir()
    with (path / "progress.csv").open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(COLUMNS)
        for i, r in enumerate(returns):
            out.writerow([i + 1, 1000 * (i + 1), r, 2 * r, 25.0, 1.0, 0.25, ""])
    return path


def test_quarters_stop_at_the_epochs_asked_for(tmp_path):
    short = _run(tmp_path / "short", [1.0] * 8)
    long = _run(tmp_path / "long", [1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 4.0, 4.0] + [100.0] * 8)
    results = tmp_path / "curves.md"
    assert curves.main(["--runs", str(short), str(long), "--epochs", "8",
                        "--results", str(results)]) == 0
    text = results.read_text()
    assert "the first 8 epochs of each run (8,000 env steps)" in text
    # the 100s after epoch 8 are left out
    assert f"| {long} | 1.00 / 2.0 / 25.0 / 1.0 / 0.25 | 2.00 / 4.0 / 25.0 / 1.0 / 0.25 | " \
           f"3.00 / 6.0 / 25.0 / 1.0 / 0.25 | 4.00 / 8.0 / 25.0 / 1.0 / 0.25 |" in text
    assert results.with_suffix(".png").stat().st_size > 0


def test_a_run_shorter_than_the_epochs_is_refused(tmp_path, capsys):
    short = _run(tmp_path / "short", [1.0] * 4)
    with pytest.raises(SystemExit) as exit_:
        curves.main(["--runs", str(short), "--epochs", "8", "--results",
                     str(tmp_path / "c.md")])
    assert exit_.value.code == 2
    assert f"{short / 'progress.csv'}: 4 epochs, expected at least 8" in capsys.readouterr().err
