"""Synthetic batches for the algorithm tests: real networks, hand-made advantages."""

from __future__ import annotations

import pytest
import torch

from costar_data.rl.algos.batch import Batch, standardize
from costar_data.rl.config import RLConfig
from costar_data.rl.networks import ActorCritic


def synthetic_batch(ac: ActorCritic, n: int = 512, seed: int = 0,
                    reward_sign: float = 1.0, cost_sign: float = 1.0, tasks: int = 1) -> Batch:
    """Actions sampled from ``ac``; reward and cost advantages both grow with the first action
    coordinate (times ``reward_sign`` / ``cost_sign``), so the two objectives disagree. Samples
    belong to ``tasks`` tasks in turn (``task = i % tasks``), and the context's first input says
    which (±1 for two tasks), so a policy can act differently per task."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, ac.obs_dim, generator=gen)
    ctx = torch.randn(n, ac.context_dim, generator=gen)
    task = torch.arange(n) % tasks
    if tasks > 1:
        ctx[:, 0] = 2.0 * task.float() / (tasks - 1) - 1.0
    x = ac.inputs(obs, ctx)
    with torch.no_grad():
        dist = ac.actor(x)
        action = dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=gen)
        logp = dist.log_prob(action).sum(-1)
    signal = standardize(action[:, 0] - dist.loc[:, 0])
    return Batch(x=x, action=action, logp=logp, adv_r=reward_sign * signal,
                 adv_c=cost_sign * signal, target_r=x[:, :2].sum(-1),
                 target_c=3.0 + 2.0 * torch.tanh(x[:, 0]), task=task)


@pytest.fixture
def make_batch():
    return synthetic_batch


@pytest.fixture
def small_cfg() -> RLConfig:
    return RLConfig(hidden_sizes=(32, 32), update_iters=2, batch_size=128,
                    cup_update_iters=3, cup_batch_size=128)


@pytest.fixture
def small_ac(small_cfg: RLConfig) -> ActorCritic:
    torch.manual_seed(0)
    return ActorCritic(obs_dim=6, context_dim=3, act_dim=2, cfg=small_cfg)
