"""What CRPO's per-task decisions are for: a policy whose cost follows its τ, τ held out included.

A one-step constrained bandit stands in for an env, so the closed loop (act, judge each task by
its own recent episodes, CRPO update, again) runs in seconds: the policy reads τ (the MCRPO
context), an action a earns reward a and costs 25 + 15·a, so the best policy within τ spends
exactly τ. Trained on τ 10, 20, 30, 40 with per-task decisions, its expected cost must rise
with τ, also at the unseen τ 15, 25, 35, and sit near each trained τ; the pooled ablation
(one decision from all tasks' episodes) must not separate them. This is the Fig. 4 property
that ``benchmarks/tau_behaviour.py`` measures on the real envs, at a size CI can run.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from costar_data.rl.algos.batch import Batch, center, standardize
from costar_data.rl.algos.crpo import CRPO
from costar_data.rl.config import RLConfig
from costar_data.rl.episodes import EpisodeStats, RecentEpisodes
from costar_data.rl.networks import ActorCritic

TRAIN_TAUS = (10.0, 20.0, 30.0, 40.0)
HELD_OUT_TAUS = (15.0, 25.0, 35.0)
ETA = 2.0


def _cost(action: torch.Tensor) -> torch.Tensor:
    return 25.0 + 15.0 * action


def _inputs(ac: ActorCritic, taus: torch.Tensor) -> torch.Tensor:
    return ac.inputs(torch.ones(len(taus), 1), (taus / 40.0)[:, None])


def _expected_cost(ac: ActorCritic, taus: tuple[float, ...]) -> np.ndarray:
    """E[cost] of the stochastic policy at each τ (cost is linear in the action)."""
    with torch.no_grad():
        mean = ac.actor(_inputs(ac, torch.tensor(taus))).loc[:, 0]
    return _cost(mean).numpy()


def _train(rule: str, epochs: int = 80, per_task: int = 256) -> ActorCritic:
    cfg = RLConfig(hidden_sizes=(32, 32), update_iters=1, batch_size=512, constraint=rule,
                   distance=ETA, target_kl=0.05)
    torch.manual_seed(0)
    ac = ActorCritic(obs_dim=1, context_dim=1, act_dim=1, cfg=cfg)
    algo = CRPO(ac, cfg)
    recent = RecentEpisodes(cfg.cost_window, cfg.task_cost_window)
    ids = [f"tau={tau:g}" for tau in TRAIN_TAUS]
    gen = torch.Generator().manual_seed(0)
    task = torch.arange(len(TRAIN_TAUS) * per_task) % len(TRAIN_TAUS)  # tasks in turn, as envs
    taus = torch.tensor(TRAIN_TAUS)[task]
    for _ in range(epochs):
        x = _inputs(ac, taus)
        with torch.no_grad():
            dist = ac.actor(x)
            action = dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=gen)
            logp = dist.log_prob(action).sum(-1)
        reward, cost = action[:, 0], _cost(action[:, 0])
        for i, tau in enumerate(taus.tolist()):  # every sample is a finished episode
            recent.add(EpisodeStats(ids[int(task[i])], float(reward[i]), float(cost[i]), tau, 1))
        baseline = torch.stack([reward[task == t].mean() for t in range(len(ids))])[task]
        batch = Batch(x=x, action=action, logp=logp, adv_r=standardize(reward - baseline),
                      adv_c=center(cost - _cost(baseline)), target_r=reward, target_c=cost,
                      task=task)
        algo.update(batch, recent.cost_excess(ids, rule))
    return ac


def _ranks_strictly_increase(values: np.ndarray) -> bool:
    return bool(np.all(np.diff(values) > 0))


@pytest.fixture(scope="module")
def per_task() -> ActorCritic:
    return _train("task")


def test_per_task_decisions_make_cost_follow_tau_held_out_included(per_task):
    every = tuple(sorted(TRAIN_TAUS + HELD_OUT_TAUS))
    cost = _expected_cost(per_task, every)
    assert _ranks_strictly_increase(cost), dict(zip(every, cost.round(1), strict=True))
    trained = _expected_cost(per_task, TRAIN_TAUS)
    # near τ + η: CRPO alternates reward and cost steps (each ~2 cost units at this step size),
    # so a task's cost swings a few units around that fixed point from one epoch to the next
    assert np.all(np.abs(trained - (np.array(TRAIN_TAUS) + ETA)) <= 4.0), trained.round(1)
    assert cost[-1] - cost[0] >= 20.0  # τ 40 vs τ 10: the policy spends what each τ allows


def test_pooled_decisions_do_not_separate_the_thresholds(per_task):
    pooled = _train("pooled")
    spread_pooled = np.ptp(_expected_cost(pooled, TRAIN_TAUS))
    spread_task = np.ptp(_expected_cost(per_task, TRAIN_TAUS))
    assert spread_pooled < 0.5 * spread_task, (spread_pooled, spread_task)

