"""The Lagrange multipliers against a policy that answers a penalty with a lag.

A policy's cost follows its multiplier only over epochs of learning, and the cost it is judged
by is a window of recent episodes. On that plant the plain multiplier (an integrator moved by
Adam, whose step does not shrink with the excess) oscillates around τ; the PID multiplier must
settle there (its purpose). What this plant singles out is the integral's step in proportion
to the excess, which the plain multiplier lacks; it does not test P or D on their own.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
import torch

from costar_data.rl.algos.lagrange import Lagrange, PIDLagrange
from costar_data.rl.config import RLConfig

TAU = 25.0


def _lagged_plant(multipliers, epochs: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Per epoch: the multiplier from the windowed excess, then the cost moving a tenth of the way
    towards the cost that penalty would buy (80 − 8λ, so λ* = 6.875); costs and λ per epoch."""
    cost, window = 80.0, deque([80.0] * 4, maxlen=4)
    costs, lams = [], []
    for _ in range(epochs):
        multipliers.update(np.array([np.mean(window) - TAU]))
        lam = float(multipliers.values[0])
        cost += 0.1 * (max(0.0, 80.0 - 8.0 * lam) - cost)
        window.append(cost)
        costs.append(cost)
        lams.append(lam)
    return np.array(costs), np.array(lams)


def test_pid_multiplier_settles_where_the_plain_one_oscillates():
    cfg, eta = RLConfig(), RLConfig().distance
    pid = PIDLagrange(cfg.crpo_lambda_init, cfg.crpo_pid_kp, cfg.crpo_pid_ki, cfg.crpo_pid_kd,
                      cfg.crpo_pid_d_delay, cfg.crpo_pid_ema_alpha)
    costs, lams = _lagged_plant(pid)
    late = costs[200:]
    assert np.abs(late - TAU).max() < 0.5, (late.min(), late.max())
    assert lams[-1] == pytest.approx(6.875, abs=0.1)

    plain, _ = _lagged_plant(Lagrange(cfg.crpo_lambda_init, cfg.crpo_lambda_lr, float("inf")))
    assert np.abs(plain[200:] - TAU).max() > eta, "the plant must be one the plain one fails on"


def test_pid_multipliers_move_per_task_and_keep_their_state(tmp_path):
    pid = PIDLagrange(0.0, kp=0.1, ki=0.01, kd=0.01, d_delay=3, ema_alpha=0.5, constraints=3)
    for _ in range(5):
        pid.update(np.array([20.0, -5.0, np.nan]))
    high, low, unseen = pid.values
    assert high > 1.0 and low == 0.0 and unseen == 0.0, pid.values

    again = PIDLagrange(0.0, kp=0.1, ki=0.01, kd=0.01, d_delay=3, ema_alpha=0.5, constraints=3)
    saved = tmp_path / "state.pt"
    torch.save(pid.state_dict(), saved)  # run checkpoints are read with weights_only=True
    again.load_state_dict(torch.load(saved, weights_only=True))
    for m in (pid, again):
        m.update(np.array([30.0, -5.0, 4.0]))
    assert np.array_equal(pid.values, again.values)
    with pytest.raises(ValueError, match="PID Lagrange multipliers, this run has plain"):
        Lagrange(0.0, 0.1, float("inf"), 3).load_state_dict(pid.state_dict())
    with pytest.raises(ValueError, match="plain Lagrange multipliers, this run has PID"):
        pid.load_state_dict(Lagrange(0.0, 0.1, float("inf"), 3).state_dict())
    with pytest.raises(ValueError, match=r"3 Lagrange multiplier\(s\), this run has 2 tasks"):
        PIDLagrange(0.0, 0.1, 0.01, 0.01, 3, 0.5, constraints=2).load_state_dict(pid.state_dict())
