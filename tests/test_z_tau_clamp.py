"""``benchmarks/z_tau_clamp``: the encoder it wraps sees τ clamped into its training range and
nothing else changed, so z outside the range is the z of the range's edge."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from z_tau_clamp import TauClampedEncoder, training_tau_range

from costar_data.encoder.config import EncoderConfig
from costar_data.encoder.features import token_dim
from costar_data.encoder.model import SafeTaskEncoder


def test_clamped_encoder_reads_tau_outside_its_range_as_the_edge():
    torch.manual_seed(0)
    encoder = SafeTaskEncoder(EncoderConfig(), 44, 2, env="PointGoal")
    encoder.metadata = {"tasks": ["PointGoal:A>B@500:tau=20.2", "PointGoal:A>B@500:tau=29.1"]}
    assert training_tau_range(encoder) == (20.2, 29.1)
    clamped = TauClampedEncoder(encoder, *training_tau_range(encoder))
    raw = torch.rand(3, 64, token_dim(44, 2))
    edge, outside, inside = raw.clone(), raw.clone(), raw.clone()
    edge[..., -1], outside[..., -1], inside[..., -1] = 29.1, 40.0, 25.0
    torch.testing.assert_close(clamped.prepare(outside), encoder.prepare(edge))
    torch.testing.assert_close(clamped.prepare(inside), encoder.prepare(inside))
    assert not torch.allclose(encoder.prepare(outside), encoder.prepare(edge))  # τ is read
    assert clamped.config is encoder.config  # the rest is the encoder's
    mask = torch.ones(3, 64, dtype=torch.bool)
    torch.testing.assert_close(clamped.encode_prepared(clamped.prepare(outside), mask),
                               encoder.encode_prepared(encoder.prepare(edge), mask))
