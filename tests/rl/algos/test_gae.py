"""GAE against a plain per-episode reference computed from its definition."""

from __future__ import annotations

import numpy as np
import pytest

from costar_data.rl.algos.gae import gae


def _reference(rewards, values, next_values, terminated, ended, gamma, lam):
    """A_t = Σ_l (γλ)^l δ_{t+l} within the episode (or rollout), δ with the right bootstrap."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for n in range(N):
        for t in range(T):
            total, weight = 0.0, 1.0
            for u in range(t, T):
                boot = 0.0 if terminated[u, n] else next_values[u, n]
                delta = rewards[u, n] + gamma * boot - values[u, n]
                total += weight * delta
                if ended[u, n]:
                    break
                weight *= gamma * lam
            adv[t, n] = total
    return adv


@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (0.9, 0.0), (1.0, 1.0)])
def test_gae_matches_reference(gamma, lam):
    rng = np.random.default_rng(0)
    T, N = 40, 3
    rewards = rng.normal(size=(T, N))
    values = rng.normal(size=(T, N))
    next_values = rng.normal(size=(T, N))
    ended = rng.random((T, N)) < 0.1
    terminated = ended & (rng.random((T, N)) < 0.5)
    adv, ret = gae(rewards, values, next_values, terminated, ended, gamma, lam)
    ref = _reference(rewards, values, next_values, terminated, ended, gamma, lam)
    np.testing.assert_allclose(adv, ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ret, ref + values, rtol=1e-4, atol=1e-4)
    assert adv.dtype == np.float32 and ret.dtype == np.float32


def test_truncation_bootstraps_and_termination_does_not():
    # One env, one step each: a truncated step keeps γ·V(s'), a terminated one drops it.
    rewards = np.array([[1.0, 1.0]])
    values = np.zeros((1, 2))
    next_values = np.full((1, 2), 10.0)
    ended = np.array([[True, True]])
    terminated = np.array([[False, True]])
    adv, _ = gae(rewards, values, next_values, terminated, ended, 0.5, 0.95)
    np.testing.assert_allclose(adv, [[1.0 + 0.5 * 10.0, 1.0]])


def test_monte_carlo_return_at_lambda_one():
    # λ = 1 and V = 0 inside the episode: the λ-return is the discounted sum of rewards,
    # bootstrapped with V(s') where the rollout cuts the episode.
    rewards = np.ones((5, 1))
    values = np.zeros((5, 1))
    next_values = np.zeros((5, 1))
    next_values[-1, 0] = 4.0
    none = np.zeros((5, 1), bool)
    _, ret = gae(rewards, values, next_values, none, none, 0.9, 1.0)
    expected = [sum(0.9 ** k for k in range(5 - t)) + 0.9 ** (5 - t) * 4.0 for t in range(5)]
    np.testing.assert_allclose(ret[:, 0], expected, rtol=1e-5)


def test_gae_rejects_mismatched_shapes():
    a = np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"\[T, N\]"):
        gae(a, a, np.zeros((4, 3)), a.astype(bool), a.astype(bool), 0.99, 0.95)
