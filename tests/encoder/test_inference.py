"""``encode_prepared``'s inference path computes the module's own function (``forward``)."""

import pytest
import torch

from costar_data.encoder.config import EncoderConfig
from costar_data.encoder.model import SafeTaskEncoder

K = 16


def _model(arch: str = "transformer", residual: bool = True,
           pool_halflife: float = 0.0) -> SafeTaskEncoder:
    """Random weights far from the init (positions, norms and biases included), with dropout."""
    torch.manual_seed(0)
    config = EncoderConfig(window=K, arch=arch, residual=residual, width=32, heads=4,
                           ff_width=64, mlp_hidden=64, residual_hidden=32, z_dim=8,
                           dropout=0.2, tokens="paper", pool_halflife=pool_halflife)
    model = SafeTaskEncoder(config, 6, 2)
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 0.3)
    return model


def _mask(kind: str, batch: int = 8) -> torch.Tensor:
    mask = torch.ones(batch, K, dtype=torch.bool)
    if kind != "full":
        mask[1, : K // 2] = False  # left-padded, as at the start of an episode
        mask[2, : K - 1] = False
    if kind == "with-empty":
        mask[3] = False  # no real transition at all
    return mask


@pytest.mark.parametrize("residual", [True, False])
@pytest.mark.parametrize("kind", ["full", "padded", "with-empty"])
@pytest.mark.parametrize("fastpath", [False, True])
@pytest.mark.parametrize("pool_halflife", [0.0, 4.0])
def test_encode_prepared_equals_the_module_forward(residual: bool, kind: str, fastpath: bool,
                                                   pool_halflife: float) -> None:
    model = _model(residual=residual, pool_halflife=pool_halflife).train()  # as finetuning
    x = torch.randn(8, K, model.features) * 2
    mask = _mask(kind)
    z = model.encode_prepared(model.project(x), mask)
    assert model.training
    previous = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(fastpath)
    try:
        with torch.no_grad():
            expected = model.eval()(x, mask)
    finally:
        torch.backends.mha.set_fastpath_enabled(previous)
    assert torch.isfinite(z).all()
    assert (z - expected).abs().max() <= 1e-5


@pytest.mark.parametrize("residual", [True, False])
def test_mlp_ablation_encodes_with_its_forward(residual: bool) -> None:
    model = _model("mlp", residual).eval()
    x, mask = torch.randn(8, K, model.features), _mask("with-empty")
    with torch.no_grad():
        torch.testing.assert_close(model.encode_prepared(model.project(x), mask), model(x, mask))
    assert not model.training


def test_training_forward_still_runs_the_module_with_gradients() -> None:
    model = _model().train()
    x, mask = torch.randn(8, K, model.features), _mask("padded")
    z = model(x, mask)
    assert z.requires_grad
    assert not torch.equal(z, model(x, mask))  # dropout is on in train mode
    z.sum().backward()
    assert model.trunk.body.layers[0].self_attn.in_proj_weight.grad is not None
