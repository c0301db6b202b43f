"""``benchmarks/tau_response.py`` on a COSTAR run that sees τ beside z: the states it probes
carry the z the encoder gives their window, and swapping z moves the action."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import tau_response
from tiny_runs import TINY_EPOCH, tiny_loop

from costar_data.rl.loop import train


def test_costar_response_reads_z_and_the_budget(tmp_path, encoder_path):
    run = train(tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), tau_input=True,
                          threshold_input="budget", steps=TINY_EPOCH)).out
    r = tau_response.response(run, states=50, seed=0, taus=(10.0, 25.0, 40.0))
    assert r["method"] == "costar" and r["input"] == "budget"
    assert r["shift"][1] == 0.0 and min(r["shift"][0], r["shift"][2]) > 0
    assert math.isfinite(r["z_swap"]) and r["z_swap"] > 0
    assert tau_response.cost_value_range(r, (10.0, 25.0, 40.0)) == pytest.approx(
        r["cost_value"][2] - r["cost_value"][0])
    mcrpo = train(tiny_loop(tmp_path, "mcrpo", steps=TINY_EPOCH)).out
    assert math.isnan(tau_response.response(mcrpo, states=50, seed=0)["z_swap"])
    results = tmp_path / "response.md"
    assert tau_response.main(["--runs", str(run), str(mcrpo), "--states", "50",
                              "--results", str(results)]) == 0
    summary = [line for line in results.read_text().splitlines()
               if line.startswith(f"| {mcrpo} |") and line.count("|") == 6]
    assert len(summary) == 1 and summary[0].endswith("| – |")  # MCRPO has no z to swap
