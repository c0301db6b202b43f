"""Fixtures shared across test packages."""

from pathlib import Path

import pytest
import torch

from costar_data.encoder import EncoderConfig, SafeTaskEncoder, save_checkpoint


@pytest.fixture
def encoder_path(tmp_path: Path) -> Path:
    """A tiny PointGoal encoder checkpoint (1 layer, k = 8, z of 4), randomly initialised: what
    the online loop's tests act with (a trained one costs and behaves the same there)."""
    torch.manual_seed(0)
    cfg = EncoderConfig(window=8, width=16, heads=2, layers=1, ff_width=32, z_dim=4,
                        residual_hidden=8)
    path = tmp_path / "encoder.pt"
    save_checkpoint(path, SafeTaskEncoder(cfg, obs_dim=44, act_dim=2))
    return path
