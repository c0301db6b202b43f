"""Critic fitting: the per-critic clip and the L2 penalty as Adam weight decay."""

from __future__ import annotations

import copy

import torch
from torch import nn

from costar_data.rl.algos.value_fit import (
    clip_per_module,
    critic_optimizer,
    critic_step,
    load_optimizer_state,
    parameter_groups,
)


def _grads(module: nn.Module) -> list[torch.Tensor]:
    return [p.grad.clone() for p in module.parameters()]


def test_clip_per_module_matches_torch_clip(small_ac):
    x = torch.randn(64, 9)
    for scale in (1e3, 1e-3):  # one clipped, one left alone
        ours, ref = copy.deepcopy(small_ac), copy.deepcopy(small_ac)
        for ac in (ours, ref):
            (scale * (ac.reward_critic(x).sum() + 2 * ac.cost_critic(x).sum())).backward()
        clip_per_module(parameter_groups(ours.reward_critic, ours.cost_critic), 40.0)
        for m in (ref.reward_critic, ref.cost_critic):
            nn.utils.clip_grad_norm_(m.parameters(), 40.0)
        for a, b in ((ours.reward_critic, ref.reward_critic), (ours.cost_critic, ref.cost_critic)):
            for ga, gb in zip(_grads(a), _grads(b), strict=True):
                torch.testing.assert_close(ga, gb, rtol=1e-5, atol=1e-7)


def test_weight_decay_equals_the_l2_loss_term(small_ac, make_batch):
    batch = make_batch(small_ac, n=128)
    coef = 0.001
    ours, ref = copy.deepcopy(small_ac), copy.deepcopy(small_ac)
    opt = critic_optimizer(ours, 1e-3, coef)
    ref_opt = torch.optim.Adam([*ref.reward_critic.parameters(), *ref.cost_critic.parameters()],
                               lr=1e-3)
    for _ in range(3):
        critic_step(ours, opt, batch.x, batch.target_r, batch.target_c, max_grad_norm=1e9,
                    params=parameter_groups(ours.reward_critic, ours.cost_critic))
        loss = ((ref.reward_critic(batch.x) - batch.target_r).square().mean()
                + (ref.cost_critic(batch.x) - batch.target_c).square().mean()
                + coef * sum(p.square().sum() for m in (ref.reward_critic, ref.cost_critic)
                             for p in m.parameters()))
        ref_opt.zero_grad()
        loss.backward()
        ref_opt.step()
    for a, b in zip(ours.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_a_foreach_adam_state_resumes_on_the_fused_path(small_ac, make_batch):
    # Checkpoints of earlier versions hold a ``foreach`` Adam's state; torch's own
    # load_state_dict would take that flag over. Resumed, the run keeps ``fused`` and continues
    # as the saved optimizer would have.
    batch = make_batch(small_ac, n=128)
    params = [*small_ac.reward_critic.parameters(), *small_ac.cost_critic.parameters()]
    old = torch.optim.Adam(params, lr=1e-3, weight_decay=2e-3, foreach=True)
    groups = parameter_groups(small_ac.reward_critic, small_ac.cost_critic)
    critic_step(small_ac, old, batch.x, batch.target_r, batch.target_c, 40.0, groups)
    resumed_ac = copy.deepcopy(small_ac)
    resumed = critic_optimizer(resumed_ac, 1e-3, 1e-3)
    load_optimizer_state(resumed, copy.deepcopy(old.state_dict()))  # as torch.load gives it
    assert resumed.param_groups[0]["fused"] and not resumed.param_groups[0]["foreach"]
    for ac, opt in ((small_ac, old), (resumed_ac, resumed)):
        critic_step(ac, opt, batch.x, batch.target_r, batch.target_c, 40.0,
                    parameter_groups(ac.reward_critic, ac.cost_critic))
    for a, b in zip(small_ac.parameters(), resumed_ac.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
