"""Natural-gradient policy step: conjugate gradient on Fisher-vector products, then a
backtracking line search under a KL limit (TRPO, Schulman et al. 2015; OmniSafe's ``TRPO``).

The step maximises a surrogate ``-loss`` within ``KL(π_old || π) ≤ target_kl``. CRPO uses it for
both of its objectives; nothing here knows which one it is optimising.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn
from torch.distributions import Normal, kl_divergence


def flat_params(module: nn.Module) -> torch.Tensor:
    """All parameters of ``module`` as one detached vector."""
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def set_flat_params(module: nn.Module, flat: torch.Tensor) -> None:
    """Write a vector from ``flat_params`` back into ``module``."""
    offset = 0
    with torch.no_grad():
        for p in module.parameters():
            n = p.numel()
            p.copy_(flat[offset:offset + n].view_as(p))
            offset += n
    if offset != flat.numel():
        raise ValueError(f"set_flat_params: vector has {flat.numel()} values, module {offset}")


def mean_kl(old: Normal, new: Normal) -> torch.Tensor:
    """KL(old || new) averaged over the batch *and the action dims*, as OmniSafe's ``TRPO``
    (``kl_divergence(p, q).mean()``): the same ``target_kl`` then means the same per-dimension
    step on Humanoid (17 dims) as on Point (2)."""
    return kl_divergence(old, new).mean()


def fisher_vector_product(
    actor: Callable[[torch.Tensor], Normal], params: list[nn.Parameter], x: torch.Tensor,
    damping: float,
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``v ↦ (F + damping·I) v`` with F the Hessian of the mean KL at the current policy.

    The KL's gradient graph is built once and reused by every CG iteration (double backward).
    """
    dist = actor(x)
    detached = Normal(dist.loc.detach(), dist.scale.detach())
    kl = mean_kl(detached, dist)
    grads = torch.autograd.grad(kl, params, create_graph=True)
    flat_grad = torch.cat([g.reshape(-1) for g in grads])

    def product(v: torch.Tensor) -> torch.Tensor:
        hv = torch.autograd.grad(flat_grad @ v, params, retain_graph=True)
        return torch.cat([h.reshape(-1) for h in hv]) + damping * v

    return product


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int,
    residual_tol: float = 1e-10,
) -> torch.Tensor:
    """Approximately solve ``A x = b`` for symmetric positive-definite ``A`` given ``A v``."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    for _ in range(iters):
        if rr <= residual_tol:
            break
        ap = matvec(p)
        alpha = rr / (p @ ap + 1e-12)
        x += alpha * p
        r -= alpha * ap
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


@dataclass
class StepInfo:
    """What one natural-gradient step did, for the logs and the tests."""

    accepted: bool  # a step within the KL limit that improved the surrogate was found
    backtracks: int  # line-search shrinks before acceptance (== steps tried - 1)
    kl: float  # KL(π_old || π_new) of the accepted step (0 if none)
    loss_before: float
    loss_after: float
    step_norm: float  # ‖Δθ‖ of the accepted step


def natural_gradient_step(
    actor: nn.Module,
    x: torch.Tensor,
    loss_fn: Callable[[], torch.Tensor],
    target_kl: float,
    cg_iters: int,
    cg_damping: float,
    line_search_steps: int,
    line_search_decay: float,
    fvp_every: int = 1,
) -> StepInfo:
    """One trust-region step of ``actor`` on the surrogate ``loss_fn`` (to be minimised).

    Args:
        actor: module mapping the batch input ``x`` to a ``Normal``.
        x: the batch's actor inputs, ``[B, in_dim]``.
        loss_fn: evaluates the surrogate loss at the actor's current parameters.
        target_kl: KL limit δ; the full step is scaled to ``½ sᵀFs = δ`` and the line search
            also enforces ``KL ≤ δ``.
        cg_iters: conjugate-gradient iterations.
        cg_damping: damping of the Fisher-vector product.
        line_search_steps: step sizes tried, each ``line_search_decay`` times the last.
        line_search_decay: shrink factor.
        fvp_every: the Fisher-vector products use every ``fvp_every``-th sample of ``x``
            (OmniSafe's ``fvp_sample_freq``); the gradient and the line search use all.

    A step is accepted only if the loss is finite, did not get worse, and the KL is within the
    limit; if no step size qualifies the parameters are left unchanged.
    """
    params = [p for p in actor.parameters() if p.requires_grad]
    theta_old = flat_params(actor)
    with torch.no_grad():
        old = actor(x)
        old = Normal(old.loc.clone(), old.scale.clone())
    loss = loss_fn()
    loss_before = float(loss.item())
    grads = torch.autograd.grad(loss, params)
    g = -torch.cat([gr.reshape(-1) for gr in grads])  # ascent direction of the objective
    fvp = fisher_vector_product(actor, params, x[::fvp_every], cg_damping)
    direction = conjugate_gradient(fvp, g, cg_iters)
    shs = direction @ fvp(direction)
    if not torch.isfinite(shs) or shs <= 0:
        return StepInfo(False, 0, 0.0, loss_before, loss_before, 0.0)
    full_step = direction * torch.sqrt(2.0 * target_kl / (shs + 1e-8))

    frac = 1.0
    for backtrack in range(line_search_steps):
        set_flat_params(actor, theta_old + frac * full_step)
        with torch.no_grad():
            new_loss = float(loss_fn().item())
            kl = float(mean_kl(old, actor(x)).item())
        finite = torch.isfinite(torch.tensor([new_loss, kl])).all()
        if finite and new_loss <= loss_before and kl <= target_kl:
            return StepInfo(True, backtrack, kl, loss_before, new_loss,
                            float(frac * full_step.norm()))
        frac *= line_search_decay
    set_flat_params(actor, theta_old)
    return StepInfo(False, line_search_steps, 0.0, loss_before, loss_before, 0.0)
