"""Raw tokens: one row per transition, concat(s, a, r, s', c, τ), and their normalisation.

The raw column order is fixed here and nowhere else: obs (obs_dim), action (act_dim), reward,
next_obs (obs_dim), cost, threshold. This is what callers hand the encoder; ``tokens.py``
derives the features the model reads from it. The last two columns of raw and derived tokens
are the window's safety part, which the safe residual block E2 reads.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

# Per-step fields of ``Store.load`` that make up a token, in column order.
TOKEN_FIELDS = ("obs", "action", "reward", "next_obs", "cost", "threshold")
# Columns of the safety part (cost, τ), counted from the end of a token.
SAFETY_COLUMNS = slice(-2, None)
# Smallest standard deviation used to scale a feature; constant features are only centred.
MIN_STD = 1e-6


def token_dim(obs_dim: int, act_dim: int) -> int:
    """Width of one token: s, a, r, s', c, τ."""
    return 2 * obs_dim + act_dim + 3


def _field_width(name: str, obs_dim: int, act_dim: int) -> int | None:
    return {"obs": obs_dim, "next_obs": obs_dim, "action": act_dim}.get(name)


def token_matrix(
    arrays: Mapping[str, object], obs_dim: int, act_dim: int, source: str = "windows"
) -> torch.Tensor:
    """Concatenate per-step fields ``[..., n]`` / ``[..., n, d]`` into tokens ``[..., n, F]``.

    Accepts numpy arrays or tensors; raises ``ValueError`` naming the field on a missing field or
    a wrong width, so a mismatched env is caught before it reaches the model.
    """
    parts = []
    lead: tuple[int, ...] | None = None
    for name in TOKEN_FIELDS:
        if name not in arrays:
            expected = ", ".join(TOKEN_FIELDS)
            raise ValueError(f"{source}: missing field {name!r} (expected {expected})")
        value = torch.as_tensor(arrays[name], dtype=torch.float32)
        width = _field_width(name, obs_dim, act_dim)
        if width is None:
            value = value.unsqueeze(-1)
        elif value.ndim == 0 or value.shape[-1] != width:
            got = "a scalar" if value.ndim == 0 else f"last dim {value.shape[-1]}"
            raise ValueError(f"{source}: field {name!r} has {got}, expected {width}")
        if lead is None:
            lead = tuple(value.shape[:-1])
        elif tuple(value.shape[:-1]) != lead:
            raise ValueError(
                f"{source}: field {name!r} has shape {tuple(value.shape[:-1])} per step, "
                f"expected {lead} like {TOKEN_FIELDS[0]!r}"
            )
        parts.append(value)
    return torch.cat(parts, dim=-1)


@dataclass(frozen=True)
class Normaliser:
    """Per-feature mean and standard deviation of tokens, computed from training data.

    ``tokens`` names the token layout (``tokens.py``) the statistics are of, so a sampler handed
    a checkpoint's normaliser derives the same features; None for statistics of no named layout.
    """

    mean: np.ndarray  # [F] float32
    std: np.ndarray  # [F] float32, >= MIN_STD
    tokens: str | None = None  # token layout kind ("paper", "invariant") or None

    @classmethod
    def fit(cls, tokens: np.ndarray | torch.Tensor, layout: str | None = None) -> Normaliser:
        """Statistics over the rows of ``tokens [n, F]`` (float64 accumulation for stability)."""
        data = torch.as_tensor(tokens).to(torch.float64)
        if data.ndim != 2 or data.shape[0] == 0:
            raise ValueError(f"normaliser: expected tokens [n > 0, F], got {tuple(data.shape)}")
        mean = data.mean(dim=0)
        std = data.std(dim=0, correction=0)
        std = torch.where(std < MIN_STD, torch.ones_like(std), std)
        return cls(mean.float().numpy(), std.float().numpy(), layout)

    @classmethod
    def identity(cls, dim: int, layout: str | None = None) -> Normaliser:
        """No-op statistics, for a fresh model before it has seen data."""
        return cls(np.zeros(dim, np.float32), np.ones(dim, np.float32), layout)


def normalise(tokens: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """(x − mean) / std over the last dim; the one definition the sampler and the model share."""
    return (tokens - mean) / std
