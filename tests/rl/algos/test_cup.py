"""CUP: the Lagrange multiplier and the two stages on synthetic batches."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from torch.distributions import Normal, kl_divergence

from costar_data.rl.algos.cup import CUP
from costar_data.rl.algos.lagrange import Lagrange


def test_multiplier_rises_under_violation_and_is_clamped():
    lag = Lagrange(init=0.001, lr=0.035, upper_bound=2.0)
    values = [float(lag.values[0])]
    for _ in range(20):
        lag.update(np.array([5.0]))
        values.append(float(lag.values[0]))
    assert all(b > a for a, b in itertools.pairwise(values))
    for _ in range(200):
        lag.update(np.array([50.0]))
    assert lag.values[0] == 2.0
    satisfied = Lagrange(init=0.5, lr=0.035, upper_bound=2.0)
    for _ in range(30):
        satisfied.update(np.array([-5.0]))
    assert satisfied.values[0] == 0.0


def test_one_multiplier_per_task_moving_apart():
    # Task 0 violates, task 1 is well within τ, task 2 has no finished episode yet.
    lag = Lagrange(init=0.5, lr=0.035, upper_bound=2.0, constraints=3)
    for _ in range(10):
        lag.update(np.array([5.0, -5.0, np.nan]))
    first, second, unseen = lag.values
    assert first > 0.6 and second < 0.4 and unseen == pytest.approx(0.5)
    with pytest.raises(ValueError, match="2 excesses for 3 multipliers"):
        lag.update(np.array([1.0, 1.0]))


def test_projection_lowers_cost_only_on_the_violating_task(small_ac, small_cfg, make_batch):
    # No reward signal; cost grows with the first action. Task 1 violates and task 0 does not:
    # after a few epochs task 1's multiplier is far above task 0's and the projection has
    # pushed task 1's mean action further down than task 0's.
    batch = make_batch(small_ac, n=2048, reward_sign=0.0, tasks=2)
    rows = [batch.task == 0, batch.task == 1]
    algo = CUP(small_ac, small_cfg, total_epochs=10, num_tasks=2)
    with torch.no_grad():
        before = [float(small_ac.actor(batch.x[r]).loc[:, 0].mean()) for r in rows]
    for _ in range(4):
        stats = algo.update(batch, np.array([-5.0, 10.0]))
    with torch.no_grad():
        after = [float(small_ac.actor(batch.x[r]).loc[:, 0].mean()) for r in rows]
    low, high = algo.lagrange.values
    assert high > 0.1 and low < 1e-3 and stats["charts/lagrange_multiplier_max"] == high
    assert stats["charts/violating_tasks"] == 1.0  # the same count over τ + η as CRPO's
    assert after[1] - before[1] < after[0] - before[0] - 1e-3


def test_update_raises_multiplier_and_projects_towards_lower_cost(small_ac, small_cfg,
                                                                 make_batch):
    # No reward signal; the cost grows with the first action. Under violation the projection
    # stage must push the policy mean down.
    batch = make_batch(small_ac, n=1024, reward_sign=0.0)
    algo = CUP(small_ac, small_cfg, total_epochs=10)
    algo.lagrange.multiplier.data.fill_(1.0)
    with torch.no_grad():
        before = float(small_ac.actor(batch.x).loc[:, 0].mean())
    stats = algo.update(batch, np.array([10.0]))
    with torch.no_grad():
        after = float(small_ac.actor(batch.x).loc[:, 0].mean())
    assert stats["charts/lagrange_multiplier"] > 1.0
    assert after < before - 1e-3
    assert algo.epoch == 1


def test_reward_stage_raises_reward_when_satisfied(small_ac, small_cfg, make_batch):
    batch = make_batch(small_ac, n=1024, cost_sign=0.0)
    algo = CUP(small_ac, small_cfg, total_epochs=10)
    with torch.no_grad():
        before = float(small_ac.actor(batch.x).loc[:, 0].mean())
    stats = algo.update(batch, np.array([-5.0]))
    with torch.no_grad():
        after = float(small_ac.actor(batch.x).loc[:, 0].mean())
    assert after > before + 1e-3
    assert stats["charts/lagrange_multiplier"] < small_cfg.lagrangian_init + 1e-9


def test_linear_lr_decay_and_state_round_trip(small_ac, small_cfg, make_batch):
    batch = make_batch(small_ac, n=256)
    algo = CUP(small_ac, small_cfg, total_epochs=4)
    lrs = [algo.update(batch, np.array([0.0]))["charts/actor_lr"] for _ in range(3)]
    assert lrs == [small_cfg.actor_lr * f for f in (1.0, 0.75, 0.5)]
    other = CUP(small_ac, small_cfg, total_epochs=4)
    other.load_state_dict(algo.state_dict())
    assert other.epoch == 3 and np.array_equal(other.lagrange.values, algo.lagrange.values)
    with pytest.raises(ValueError, match="1 Lagrange multiplier"):
        CUP(small_ac, small_cfg, total_epochs=4, num_tasks=8).load_state_dict(algo.state_dict())


def test_fused_stage_one_step_equals_separate_critic_and_actor_steps(small_ac, small_cfg,
                                                                      make_batch):
    # OmniSafe's stage 1 takes a critic step, then an actor step, per minibatch, each with its
    # own Adam. CUP here sums the losses into one backward and one Adam with two groups: the
    # parameters are disjoint, so the result must be the same.
    import copy
    from dataclasses import replace

    from costar_data.rl.algos.value_fit import critic_optimizer, critic_step, parameter_groups
    from costar_data.rl.networks import GaussianActor

    cfg = replace(small_cfg, cup_update_iters=1, target_kl=1e9, linear_lr_decay=False,
                  max_grad_norm=0.5)
    batch = make_batch(small_ac, n=512, tasks=2)
    ref = copy.deepcopy(small_ac)
    fused = CUP(small_ac, cfg, total_epochs=4, num_tasks=2, seed=5)
    fused.update(batch, np.array([1.0, 1.0]))

    gen = torch.Generator().manual_seed(5)
    actor_opt = torch.optim.Adam(ref.actor.parameters(), lr=cfg.actor_lr)
    critic_opt = critic_optimizer(ref, cfg.cup_critic_lr, cfg.critic_norm_coef)
    critics = parameter_groups(ref.reward_critic, ref.cost_critic)

    def actor_step(loss):
        actor_opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(ref.actor.parameters(), cfg.max_grad_norm)
        actor_opt.step()

    for mb in batch.minibatches(cfg.cup_batch_size, gen):
        critic_step(ref, critic_opt, mb.x, mb.target_r, mb.target_c, cfg.max_grad_norm, critics)
        ratio = torch.exp(GaussianActor.log_prob(ref.actor(mb.x), mb.action) - mb.logp)
        clipped = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip)
        actor_step(-torch.min(ratio * mb.adv_r, clipped * mb.adv_r).mean())
    with torch.no_grad():
        stage_one = ref.actor(batch.x)
    # OmniSafe's CUP projection loss, written out: λ_task · coef · ratio · A_c + KL to stage 1.
    multiplier = fused.lagrange.multiplier.detach()
    coef = (1.0 - cfg.gamma * cfg.lam) / (1.0 - cfg.gamma)
    shuffled, (loc, scale) = batch.shuffled(gen, stage_one.loc, stage_one.scale)
    for start, stop in batch.spans(cfg.cup_batch_size):
        mb = shuffled.view(start, stop)
        dist = ref.actor(mb.x)
        ratio = torch.exp(dist.log_prob(mb.action).sum(-1) - mb.logp)
        kl = kl_divergence(dist, Normal(loc[start:stop], scale[start:stop])).sum(-1)
        actor_step((multiplier[mb.task] * coef * ratio * mb.adv_c + kl).mean())
    for ours, theirs in ((small_ac.reward_critic, ref.reward_critic),
                         (small_ac.cost_critic, ref.cost_critic), (small_ac.actor, ref.actor)):
        for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
