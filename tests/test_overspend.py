"""``benchmarks/overspend.overspending``: where an episode's budget runs out, and the cost rates
on either side of that step beside the reference episodes over the same steps."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from overspend import overspending


def test_rates_split_at_the_step_that_overspends():
    # τ = 2: the third cost overspends at step 5, the step counts as before; the second
    # episode never overspends and counts only before
    overspent = np.array([0, 1, 0, 1, 1, 1, 1, 0, 0, 0], np.float32)
    within = np.array([0, 0, 1, 0, 0, 0, 0, 0, 0, 0], np.float32)
    reference = [np.array([0, 0, 0, 0, 0, 1, 0, 0, 0, 0], np.float32), np.zeros(10, np.float32)]
    m = overspending([overspent, within], 2.0, reference)
    assert m["overspent"] == 0.5 and m["at"] == 5
    assert m["before"] == pytest.approx(100 * (3 + 1) / (5 + 10))
    assert m["after"] == pytest.approx(100 * 2 / 5)  # steps 6–10 of the overspent episode
    assert m["control"] == pytest.approx(100 * 1 / 5)  # the same steps of its reference
    assert m["cost"] == pytest.approx(3.0)


def test_no_episode_overspends():
    m = overspending([np.zeros(4, np.float32)], 1.0, [np.ones(4, np.float32)])
    assert m["overspent"] == 0.0 and np.isnan(m["at"]) and np.isnan(m["after"])
    assert np.isnan(m["control"]) and m["before"] == 0.0


def test_episodes_of_unequal_length_cannot_be_paired():
    with pytest.raises(ValueError, match="full length"):
        overspending([np.zeros(4, np.float32)], 1.0, [np.zeros(3, np.float32)])
