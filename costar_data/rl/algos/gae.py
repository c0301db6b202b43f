"""Generalised advantage estimation (Schulman et al. 2016) over a vector-env rollout.

Used for the reward and the cost advantage alike (each with its own γ and λ). Arrays are
``[T, N]``: T steps of N envs. Episodes may end anywhere inside the rollout, and the rollout may
cut an episode; the two kinds of end differ only in the bootstrap:

- ``terminated``: the MDP ended, the value after the step is 0;
- truncated (TimeLimit) or cut by the rollout end: bootstrap from V(s'), which the caller passes
  in ``next_values`` evaluated on the true next observation (the ``final_obs`` for an episode
  the vector env reset).
"""

from __future__ import annotations

import numpy as np


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    ended: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(λ) advantages and λ-returns (the critics' regression targets).

    Args:
        rewards: ``[T, N]`` reward (or cost) of each step.
        values: ``[T, N]`` V(s_t).
        next_values: ``[T, N]`` V(s'_t) on the true next observation of each step.
        terminated: ``[T, N]`` bool, the step ended the MDP (no bootstrap).
        ended: ``[T, N]`` bool, the step ended the episode (terminated or truncated), so the
            advantage recursion does not run across it. The rollout's last row is cut by the
            caller's design and needs no flag.
        gamma: discount.
        lam: GAE λ.

    Returns:
        ``(advantages, returns)``, both ``[T, N]`` float32; ``returns = advantages + values``.
    """
    shapes = {a.shape for a in (rewards, values, next_values, terminated, ended)}
    if len(shapes) != 1 or rewards.ndim != 2:
        raise ValueError(f"gae: expected five [T, N] arrays of one shape, got {sorted(shapes)}")
    not_terminal = 1.0 - terminated.astype(np.float64)
    carry = 1.0 - ended.astype(np.float64)
    deltas = rewards + gamma * not_terminal * next_values - values
    advantages = np.zeros(rewards.shape, dtype=np.float64)
    running = np.zeros(rewards.shape[1], dtype=np.float64)
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * carry[t] * running
        advantages[t] = running
    return advantages.astype(np.float32), (advantages + values).astype(np.float32)
