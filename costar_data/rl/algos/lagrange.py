"""Projected-gradient Lagrange multipliers, one per constraint: CUP's multipliers and CRPO's
``crpo_step="lagrangian"`` weights (OmniSafe ``common.lagrange.Lagrange``)."""

from __future__ import annotations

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
        saved = state["multiplier"]
        if saved.shape != self.multiplier.shape:
            raise ValueError(f"saved state: {saved.numel()} Lagrange multiplier(s), this run has "
                             f"{self.multiplier.numel()} tasks")
        with torch.no_grad():
            self.multiplier.copy_(saved)
        self.optimizer.load_state_dict(state["optimizer"])
