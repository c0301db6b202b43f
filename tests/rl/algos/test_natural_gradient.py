"""Conjugate gradient, Fisher-vector products and the KL-limited line search."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import Normal
from torch.func import functional_call

from costar_data.rl.algos.crpo import surrogate_loss
from costar_data.rl.algos.natural_gradient import (
    conjugate_gradient,
    fisher_vector_product,
    flat_params,
    mean_kl,
    natural_gradient_step,
    set_flat_params,
)
from costar_data.rl.config import RLConfig
from costar_data.rl.networks import GaussianActor


def test_conjugate_gradient_solves_spd_system():
    gen = torch.Generator().manual_seed(0)
    m = torch.randn(20, 20, generator=gen, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(20, dtype=torch.float64)
    b = torch.randn(20, generator=gen, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=60)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-6, atol=1e-6)


def test_fisher_vector_product_is_the_kl_hessian():
    torch.manual_seed(0)
    actor = GaussianActor(3, 2, RLConfig(hidden_sizes=(4,)))
    x = torch.randn(16, 3)
    names = [n for n, _ in actor.named_parameters()]
    shapes = [p.shape for p in actor.parameters()]
    theta0 = flat_params(actor)
    with torch.no_grad():
        ref = actor(x)

    def kl_of(theta: torch.Tensor) -> torch.Tensor:
        chunks, offset = {}, 0
        for name, shape in zip(names, shapes, strict=True):
            n = shape.numel()
            chunks[name] = theta[offset:offset + n].view(shape)
            offset += n
        return mean_kl(ref, functional_call(actor, chunks, (x,)))

    hessian = torch.autograd.functional.hessian(kl_of, theta0)
    v = torch.randn_like(theta0)
    damping = 0.1
    fvp = fisher_vector_product(actor, list(actor.parameters()), x, damping)
    torch.testing.assert_close(fvp(v), hessian @ v + damping * v, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("target_kl", [0.001, 0.01, 0.05])
def test_step_respects_kl_limit_and_improves(small_ac, make_batch, target_kl):
    batch = make_batch(small_ac, n=1024)
    actor = small_ac.actor
    with torch.no_grad():
        old = actor(batch.x)
    info = natural_gradient_step(actor, batch.x, lambda: surrogate_loss(actor, batch, batch.adv_r),
                                 target_kl, cg_iters=15, cg_damping=0.1,
                                 line_search_steps=15, line_search_decay=0.8)
    assert info.accepted
    with torch.no_grad():
        kl = float(mean_kl(old, actor(batch.x)))
        after = float(surrogate_loss(actor, batch, batch.adv_r))
    assert 0 < kl <= target_kl
    assert kl == pytest.approx(info.kl, rel=1e-5)
    assert after < info.loss_before
    # The quadratic model sets the full step at KL ≈ target_kl: we use most of the region.
    assert kl > 0.3 * target_kl


def test_line_search_rejects_steps_that_do_not_improve(small_ac, make_batch):
    # A surrogate whose linear part points one way but which is so curved that every tried
    # step size makes it worse: the step must be refused and the weights left untouched.
    batch = make_batch(small_ac)
    actor = small_ac.actor
    theta0 = flat_params(actor)

    def loss_fn() -> torch.Tensor:
        moved = torch.cat([p.reshape(-1) for p in actor.parameters()]) - theta0
        return surrogate_loss(actor, batch, batch.adv_r) * 1e-6 + 1e6 * moved.square().sum()

    info = natural_gradient_step(actor, batch.x, loss_fn, 0.01, 10, 0.1, 5, 0.8)
    assert not info.accepted and info.kl == 0.0
    assert torch.equal(flat_params(actor), theta0)


def test_line_search_backtracks_to_an_improving_step(small_ac, make_batch):
    batch = make_batch(small_ac)
    actor = small_ac.actor
    theta0 = flat_params(actor)

    def loss_fn() -> torch.Tensor:
        moved = torch.cat([p.reshape(-1) for p in actor.parameters()]) - theta0
        return surrogate_loss(actor, batch, batch.adv_r) + 20.0 * moved.square().sum()

    info = natural_gradient_step(actor, batch.x, loss_fn, 0.05, 15, 0.1, 15, 0.8)
    assert info.accepted and info.backtracks > 0
    assert info.loss_after <= info.loss_before


def test_set_flat_params_round_trip_and_size_check(small_ac):
    theta = flat_params(small_ac.actor)
    set_flat_params(small_ac.actor, theta * 2)
    torch.testing.assert_close(flat_params(small_ac.actor), theta * 2)
    with pytest.raises(ValueError, match="values"):
        set_flat_params(small_ac.actor, torch.zeros(theta.numel() + 1))


def test_mean_kl_averages_over_action_dims_as_omnisafe_trpo():
    # OmniSafe TRPO: kl_divergence(p, q).mean() over samples and dims. With every dim shifted
    # alike the KL must not grow with the number of dims (the sum would be act_dim times larger).
    kls = []
    for dims in (2, 17):
        old = Normal(torch.zeros(64, dims), torch.ones(64, dims))
        new = Normal(torch.full((64, dims), 0.1), torch.ones(64, dims))
        kls.append(float(mean_kl(old, new)))
    assert kls[0] == pytest.approx(0.005) and kls[1] == pytest.approx(kls[0])
