"""Lagrange multipliers, one per constraint: projected gradient (CUP's multipliers and CRPO's
``crpo_step="lagrangian"`` weights, OmniSafe ``common.lagrange.Lagrange``) and PID-controlled
(CRPO's ``crpo_step="pid-lagrangian"``, OmniSafe ``common.pid_lagrange.PIDLagrangian``)."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch
from torch import nn


class Lagrange:
    """Projected-gradient Lagrange multipliers, one per constraint (OmniSafe
    ``common.lagrange.Lagrange``; Adam is elementwise, so each moves on its own excess)."""

    def __init__(self, init: float, lr: float, upper_bound: float, constraints: int = 1) -> None:
        self.multiplier = nn.Parameter(torch.full((constraints,), max(init, 1e-5)))
        self.upper_bound = upper_bound
        self.optimizer = torch.optim.Adam([self.multiplier], lr=lr)

    @property
    def values(self) -> np.ndarray:
        return self.multiplier.detach().numpy().copy()

    def update(self, cost_excess: np.ndarray) -> None:
        """Raise λ_k while constraint k is violated (``cost_excess[k] > 0``), lower it otherwise;
        a NaN excess (no evidence yet) leaves λ_k unchanged."""
        excess = torch.as_tensor(np.asarray(cost_excess, np.float32).reshape(-1))
        if excess.shape != self.multiplier.shape:
            raise ValueError(f"Lagrange.update: {excess.numel()} excesses for "
                             f"{self.multiplier.numel()} multipliers")
        known = torch.isfinite(excess)
        if not bool(known.any()):
            return
        self.optimizer.zero_grad()
        loss = -(self.multiplier[known] * excess[known]).sum()
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            self.multiplier.clamp_(0.0, self.upper_bound)

    def state_dict(self) -> dict[str, Any]:
        return {"multiplier": self.multiplier.detach().clone(),
                "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "multiplier" not in state:
            raise ValueError("saved state: PID Lagrange multipliers, this run has plain ones "
                             "(another crpo_step)")
        saved = state["multiplier"]
        if saved.shape != self.multiplier.shape:
            raise ValueError(f"saved state: {saved.numel()} Lagrange multiplier(s), this run has "
                             f"{self.multiplier.numel()} tasks")
        with torch.no_grad():
            self.multiplier.copy_(saved)
        self.optimizer.load_state_dict(state["optimizer"])


class PIDLagrange:
    """PID-controlled Lagrange multipliers, one per constraint (Stooke, Achiam & Abbeel 2020;
    OmniSafe ``common.pid_lagrange.PIDLagrangian`` with ``sum_norm``, per task).

    The plain multiplier is an integrator alone; behind the lag of a policy that takes epochs to
    change its cost it winds up and oscillates (``docs/ARCHITECTURE.md``). Here
    ``λ = max(0, kp·P + I + kd·D)`` with ``I += ki·excess`` (kept ≥ 0), ``P`` an EMA of the
    excess and ``D`` the rise of that same EMA over the last ``d_delay`` updates (only a rise
    counts). Fed the excess (cost − τ) rather than the cost, so ``D`` carries no warm-up of τ;
    with τ fixed per task the two differ only there, and OmniSafe's two EMAs (P's of the
    excess, D's of the cost) are then one at its default of one α for both.
    """

    _ARRAYS = ("integral", "excess_ema", "penalty")

    def __init__(self, init: float, kp: float, ki: float, kd: float, d_delay: int,
                 ema_alpha: float, constraints: int = 1) -> None:
        self.kp, self.ki, self.kd, self.ema_alpha = kp, ki, kd, ema_alpha
        self.integral = np.full(constraints, float(init))
        self.excess_ema = np.zeros(constraints)
        # per constraint the excess EMA of up to d_delay updates ago (OmniSafe's cost_ds)
        self.history = [deque([0.0], maxlen=d_delay) for _ in range(constraints)]
        self.penalty = np.zeros(constraints)

    @property
    def values(self) -> np.ndarray:
        return self.penalty.copy()

    @property
    def multiplier(self) -> torch.Tensor:
        return torch.as_tensor(self.penalty, dtype=torch.float32)

    def update(self, cost_excess: np.ndarray) -> None:
        """One PID step per constraint on its excess; NaN (no evidence yet) leaves it as it is."""
        excess = np.asarray(cost_excess, np.float64).reshape(-1)
        if excess.shape != self.integral.shape:
            raise ValueError(f"PIDLagrange.update: {excess.size} excesses for "
                             f"{self.integral.size} multipliers")
        a = self.ema_alpha
        for k in np.flatnonzero(np.isfinite(excess)):
            e = excess[k]
            self.integral[k] = max(0.0, self.integral[k] + self.ki * e)
            self.excess_ema[k] = a * self.excess_ema[k] + (1.0 - a) * e
            rise = max(0.0, self.excess_ema[k] - self.history[k][0])
            self.penalty[k] = max(0.0, self.kp * self.excess_ema[k] + self.integral[k]
                                  + self.kd * rise)
            self.history[k].append(float(self.excess_ema[k]))

    def state_dict(self) -> dict[str, Any]:
        # tensors and Python floats: run checkpoints are read with torch.load(weights_only=True)
        arrays = {name: torch.as_tensor(getattr(self, name)) for name in self._ARRAYS}
        return {**arrays, "history": [[float(v) for v in h] for h in self.history]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "integral" not in state:
            raise ValueError("saved state: plain Lagrange multipliers, this run has PID ones "
                             "(another crpo_step)")
        saved = np.asarray(state["integral"])
        if saved.shape != self.integral.shape:
            raise ValueError(f"saved state: {saved.size} Lagrange multiplier(s), this run has "
                             f"{self.integral.size} tasks")
        for name in self._ARRAYS:
            setattr(self, name, np.asarray(state[name], np.float64).copy())
        for h, saved_h in zip(self.history, state["history"], strict=True):
            h.clear()
            h.extend(float(v) for v in saved_h)
