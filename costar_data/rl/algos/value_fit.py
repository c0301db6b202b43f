"""Reward and cost critics by MSE, shared by CRPO and CUP.

As OmniSafe's ``PolicyGradient._update_reward_critic`` / ``_update_cost_critic``: MSE to the
λ-return plus an L2 penalty ``critic_norm_coef · Σθ²``, gradients clipped per critic to
``max_grad_norm``. Two deliberate implementation choices, both for speed (the critic passes are
the loop's largest update cost, ``benchmarks/results/loop.md``):

- the penalty's gradient ``2·coef·θ`` is applied as Adam's (coupled, non-decoupled)
  ``weight_decay``, which is the same gradient without 12 extra tensor ops per step; it is added
  after the clip instead of before, which only matters when the clip binds (norm > 40, rare);
- both critics share one Adam (its state is per parameter and the critics' parameters are
  disjoint, so this equals two optimisers), and the per-critic clip computes both norms in one
  fused call and rescales only when a norm exceeds the limit;
- Adam is PyTorch's ``fused`` one: one kernel over all parameters instead of the ``foreach``
  path's per-tensor loop on CPU (CRPO's update, mostly these critic steps, 0.64× the time,
  ``benchmarks/results/update.md``); same update rule, rounding aside.
"""

from __future__ import annotations

import torch
from torch import nn

from costar_data.rl.algos.batch import Batch
from costar_data.rl.networks import ActorCritic


def critic_optimizer(ac: ActorCritic, lr: float, norm_coef: float) -> torch.optim.Adam:
    """Adam over both critics; ``norm_coef`` becomes ``weight_decay = 2·norm_coef``."""
    return torch.optim.Adam(
        [*ac.reward_critic.parameters(), *ac.cost_critic.parameters()], lr=lr,
        weight_decay=2.0 * norm_coef, fused=True,
    )


def load_optimizer_state(optimizer: torch.optim.Optimizer, state: dict) -> None:
    """``optimizer.load_state_dict(state)``, keeping the optimizer's own ``fused``/``foreach``
    choice: torch takes them from the saved groups, which would turn a run resumed from a
    checkpoint of an earlier version (``foreach``) back to the slower path."""
    flags = [(group["fused"], group["foreach"]) for group in optimizer.param_groups]
    optimizer.load_state_dict(state)
    for group, (fused, foreach) in zip(optimizer.param_groups, flags, strict=True):
        group.update(fused=fused, foreach=foreach)


def parameter_groups(*modules: nn.Module) -> tuple[list[nn.Parameter], ...]:
    """Each module's parameters as a list, built once (``Module.parameters()`` walks the module
    tree on every call, a measurable share of a 64-sample minibatch step)."""
    return tuple(list(m.parameters()) for m in modules)


def clip_per_module(params: tuple[list[nn.Parameter], ...], max_norm: float) -> None:
    """``clip_grad_norm_`` on each parameter group separately, with one norm computation."""
    groups = [[p.grad for p in group if p.grad is not None] for group in params]
    norms = torch._foreach_norm([g for group in groups for g in group])
    start = 0
    for group in groups:
        if not group:  # a module the loss did not reach
            continue
        total = float(torch.stack(norms[start:start + len(group)]).norm())
        start += len(group)
        if total > max_norm:
            torch._foreach_mul_(group, max_norm / (total + 1e-6))


def critic_losses(ac: ActorCritic, x: torch.Tensor, target_r: torch.Tensor,
                  target_c: torch.Tensor) -> torch.Tensor:
    """The two critics' MSEs on a minibatch, ``[2]`` (reward, cost), with their graph."""
    return torch.stack([(ac.reward_critic(x) - target_r).square().mean(),
                        (ac.cost_critic(x) - target_c).square().mean()])


def critic_step(ac: ActorCritic, optimizer: torch.optim.Optimizer, x: torch.Tensor,
                target_r: torch.Tensor, target_c: torch.Tensor, max_grad_norm: float,
                params: tuple[list[nn.Parameter], ...]) -> torch.Tensor:
    """One Adam step of both critics on a minibatch (``params``: their ``parameter_groups``);
    returns the two MSEs (detached, ``[2]``)."""
    mse = critic_losses(ac, x, target_r, target_c)
    optimizer.zero_grad(set_to_none=True)
    mse.sum().backward()
    clip_per_module(params, max_grad_norm)
    optimizer.step()
    return mse.detach()


def fit_critics(ac: ActorCritic, optimizer: torch.optim.Optimizer, batch: Batch, iters: int,
                batch_size: int, max_grad_norm: float,
                generator: torch.Generator) -> dict[str, float]:
    """``iters`` shuffled passes over ``batch``; returns the last pass's mean MSEs."""
    last = torch.zeros(2)
    params = parameter_groups(ac.reward_critic, ac.cost_critic)
    for _ in range(iters):
        total, count = torch.zeros(2), 0
        for mb in batch.minibatches(batch_size, generator):
            total += critic_step(ac, optimizer, mb.x, mb.target_r, mb.target_c, max_grad_norm,
                                 params)
            count += 1
        last = total / max(count, 1)
    return {"losses/value_reward": float(last[0]), "losses/value_cost": float(last[1])}
