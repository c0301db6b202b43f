import dataclasses

import numpy as np
import pytest
import torch

from costar_data.encoder.config import EncoderConfig
from costar_data.encoder.features import Normaliser, normalise, token_dim
from costar_data.encoder.model import SafeTaskEncoder

OBS_DIM, ACT_DIM, K = 6, 2, 16
ARCHS = [("transformer", True), ("transformer", False), ("mlp", True), ("mlp", False)]


def _model(arch: str, residual: bool, seed: int = 0) -> SafeTaskEncoder:
    torch.manual_seed(seed)
    config = EncoderConfig(window=K, arch=arch, residual=residual, width=32, ff_width=64,
                           mlp_hidden=64, residual_hidden=32, z_dim=8, tokens="paper")
    features = token_dim(OBS_DIM, ACT_DIM)
    stats = Normaliser(np.linspace(-1, 1, features).astype(np.float32),
                       np.linspace(0.5, 2, features).astype(np.float32))
    return SafeTaskEncoder(config, OBS_DIM, ACT_DIM, stats).eval()


def _windows(batch: int, length: int = K) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    return {
        "obs": rng.normal(size=(batch, length, OBS_DIM)).astype(np.float32),
        "action": rng.uniform(-1, 1, (batch, length, ACT_DIM)).astype(np.float32),
        "reward": rng.normal(size=(batch, length)).astype(np.float32),
        "next_obs": rng.normal(size=(batch, length, OBS_DIM)).astype(np.float32),
        "cost": (rng.random((batch, length)) < 0.3).astype(np.float32),
        "threshold": np.full((batch, length), 25.0, np.float32),
    }


def _left_padded_mask(batch: int) -> torch.Tensor:
    valid = torch.tensor([K, K // 2, 1, 0] * (batch // 4))
    return torch.arange(K).unsqueeze(0) >= (K - valid).unsqueeze(1)


@pytest.mark.parametrize(("arch", "residual"), ARCHS)
def test_padded_windows_give_finite_z_that_ignores_padding(arch: str, residual: bool) -> None:
    model = _model(arch, residual)
    x = torch.randn(8, K, model.features)
    mask = _left_padded_mask(8)
    z = model(x, mask)
    assert z.shape == (8, 8)
    assert torch.isfinite(z).all()
    scrambled = torch.where(mask.unsqueeze(-1), x, torch.randn_like(x) * 100)
    torch.testing.assert_close(model(scrambled, mask), z)


@pytest.mark.parametrize(("arch", "residual"), ARCHS)
def test_z_depends_on_window_content_and_on_the_safety_part(arch: str, residual: bool) -> None:
    model = _model(arch, residual)
    x = torch.randn(4, K, model.features)
    mask = torch.ones(4, K, dtype=torch.bool)
    changed = x.clone()
    changed[..., -2] += 3.0  # the cost column
    assert not torch.allclose(model(changed, mask), model(x, mask))


def test_residual_block_reads_only_cost_and_threshold() -> None:
    model = _model("transformer", True)
    assert model.residual is not None
    x = torch.randn(4, K, model.features)
    mask = _left_padded_mask(4)
    trunk_only = model.trunk(x * mask.unsqueeze(-1), mask)
    residual = model(x, mask) - trunk_only
    other = x.clone()
    other[..., :-2] = torch.randn_like(other[..., :-2])
    torch.testing.assert_close(model(other, mask) - model.trunk(other * mask.unsqueeze(-1), mask),
                               residual)


def test_forward_keeps_leading_dims() -> None:
    model = _model("transformer", True)
    x = torch.randn(2, 3, 4, K, model.features)
    mask = torch.ones(2, 3, 4, K, dtype=torch.bool)
    z = model(x, mask)
    assert z.shape == (2, 3, 4, 8)
    torch.testing.assert_close(z[1, 2], model(x[1, 2], mask[1, 2]))


def test_encode_normalises_raw_fields_and_tokens_alike() -> None:
    model = _model("transformer", True)
    windows = _windows(4)
    mask = _left_padded_mask(4)
    z = model.encode(windows, mask)
    tokens = torch.cat([torch.as_tensor(windows[n]).reshape(4, K, -1) for n in
                        ("obs", "action", "reward", "next_obs", "cost", "threshold")], dim=-1)
    expected = model(normalise(tokens, model.feature_mean, model.feature_std), mask)
    torch.testing.assert_close(z, expected)
    torch.testing.assert_close(model.encode(tokens, mask), expected)
    assert not z.requires_grad


def test_encode_is_deterministic_in_train_mode_and_keeps_the_mode() -> None:
    torch.manual_seed(0)
    config = EncoderConfig(window=K, width=32, ff_width=64, residual_hidden=32, z_dim=8,
                           dropout=0.5, tokens="paper")
    model = SafeTaskEncoder(config, OBS_DIM, ACT_DIM).train()
    windows = _windows(4)
    assert torch.equal(model.encode(windows), model.encode(windows))
    assert model.training


def test_encode_left_pads_short_windows() -> None:
    model = _model("transformer", True)
    short = _windows(4, length=5)
    padded = {name: np.concatenate([np.zeros((4, K - 5, *a.shape[2:]), a.dtype), a], axis=1)
              for name, a in short.items()}
    mask = torch.arange(K).expand(4, K) >= K - 5
    torch.testing.assert_close(model.encode(short), model.encode(padded, mask))


@pytest.mark.parametrize(("field", "shape", "match"), [
    ("obs", (4, K, OBS_DIM + 1), "field 'obs' has last dim 7, expected 6"),
    ("action", (4, K, 3), "field 'action' has last dim 3, expected 2"),
    ("cost", (4, K - 1), "field 'cost' has shape"),
])
def test_encode_rejects_wrong_field_shapes(field: str, shape: tuple, match: str) -> None:
    windows = _windows(4)
    windows[field] = np.zeros(shape, np.float32)
    with pytest.raises(ValueError, match=match):
        _model("transformer", True).encode(windows)


def test_encode_rejects_missing_fields_long_windows_and_bad_masks() -> None:
    model = _model("mlp", True)
    windows = _windows(2)
    del windows["threshold"]
    with pytest.raises(ValueError, match="missing field 'threshold'"):
        model.encode(windows)
    with pytest.raises(ValueError, match="at most k=16"):
        model.encode(_windows(2, length=K + 1))
    with pytest.raises(ValueError, match="mask: expected shape"):
        model.encode(_windows(2), torch.ones(2, K - 1, dtype=torch.bool))


@pytest.mark.parametrize(("overrides", "match"), [
    ({"window": 0}, "window"), ({"arch": "rnn"}, "arch"), ({"heads": 3}, "divisor of width"),
    ({"dropout": 1.0}, "dropout"), ({"temperature": 0.0}, "temperature"),
    ({"pool_halflife": -1.0}, "pool_halflife"),
])
def test_bad_config_values_raise(overrides: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        EncoderConfig(**overrides)


def test_recency_pooling_weighs_the_newest_tokens_most() -> None:
    # The same weights pooled by the mean and with a half-life of 1 step: changing the
    # window's oldest token moves the recency-pooled z less, its newest token moves it more.
    model = _model("transformer", residual=False)
    mean, recent = (SafeTaskEncoder(dataclasses.replace(model.config, pool_halflife=halflife),
                                    OBS_DIM, ACT_DIM, model.normaliser).eval()
                    for halflife in (0.0, 1.0))
    for m in (mean, recent):
        m.load_state_dict(model.state_dict())  # the pooling weights are not state
    torch.testing.assert_close(recent.trunk.pool[-3:], torch.tensor([0.25, 0.5, 1.0]))
    x = torch.randn(16, K, mean.features)
    mask = torch.ones(16, K, dtype=torch.bool)
    moved = {}
    for position in (0, K - 1):
        changed = x.clone()
        changed[:, position] += 2.0
        with torch.no_grad():
            moved[position] = [(m(changed, mask) - m(x, mask)).norm(dim=1).mean().item()
                               for m in (mean, recent)]
    # Attention carries the oldest token's change into every token, so it does not vanish
    # (0.07 against 0.10 at this seed); the newest token's moves z ~7x as far.
    assert moved[0][1] < 0.8 * moved[0][0]
    assert moved[K - 1][1] > 4.0 * moved[K - 1][0]
