"""CRPO's per-task constraint decisions and full CRPO updates on synthetic batches."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from costar_data.rl.algos.crpo import CRPO, violating_tasks
from costar_data.rl.episodes import EpisodeStats, RecentEpisodes


def _mean_action(ac, batch, rows=slice(None)) -> float:
    with torch.no_grad():
        return float(ac.actor(batch.x[rows]).loc[:, 0].mean())


@pytest.mark.parametrize("excess,expected", [(5.0, True), (2.0001, True), (2.0, False),
                                             (-10.0, False), (np.nan, False)])
def test_a_task_steps_on_cost_above_eta_and_on_reward_without_evidence(excess, expected):
    assert bool(violating_tasks(np.array([excess]), distance=2.0)[0]) is expected


@pytest.mark.parametrize("excess", [-3.0, 0.0, 1.5, np.nan])
def test_reward_step_when_within_threshold(small_ac, small_cfg, make_batch, excess):
    # Advantages: larger first action → more reward and more cost. A reward step must raise
    # the policy mean; the cost advantage must be ignored.
    batch = make_batch(small_ac, n=1024)
    algo = CRPO(small_ac, small_cfg)
    before = _mean_action(small_ac, batch)
    stats = algo.update(batch, np.array([excess]))
    assert stats["charts/cost_step_fraction"] == 0.0 and stats["charts/step_accepted"] == 1.0
    assert _mean_action(small_ac, batch) > before + 1e-3
    assert (algo.reward_samples, algo.cost_samples) == (1024, 0)


@pytest.mark.parametrize("excess", [2.5, 40.0])
def test_cost_step_when_violated(small_ac, small_cfg, make_batch, excess):
    batch = make_batch(small_ac, n=1024)
    algo = CRPO(small_ac, small_cfg)
    before = _mean_action(small_ac, batch)
    stats = algo.update(batch, np.array([excess]))
    assert stats["charts/cost_step_fraction"] == 1.0 and stats["charts/step_accepted"] == 1.0
    assert _mean_action(small_ac, batch) < before - 1e-3
    assert stats["losses/approx_kl"] <= small_cfg.target_kl
    assert (algo.reward_samples, algo.cost_samples) == (0, 1024)


def test_per_task_decisions_push_each_task_its_own_way(small_ac, small_cfg, make_batch):
    # Two tasks, told apart by the context. Task 1 violates (excess 10 > η), task 0 does not:
    # one update must lower task 1's action (along −A_c) and raise task 0's (along A_r). The
    # pooled rule (mean excess 4.5 for both) moves both the same way: that is the difference.
    batch = make_batch(small_ac, n=2048, tasks=2)
    rows = [batch.task == 0, batch.task == 1]
    excess = np.array([-1.0, 10.0])
    state = {k: v.clone() for k, v in small_ac.state_dict().items()}
    algo = CRPO(small_ac, replace(small_cfg, target_kl=0.05))
    before = [_mean_action(small_ac, batch, r) for r in rows]
    stats = algo.update(batch, excess)
    after = [_mean_action(small_ac, batch, r) for r in rows]
    assert stats["charts/violating_tasks"] == 1.0 and stats["charts/cost_step_fraction"] == 0.5
    assert after[0] > before[0] + 1e-3, "the task within τ + η must move along A_r"
    assert after[1] < before[1] - 1e-3, "the violating task must move along −A_c"

    small_ac.load_state_dict(state)
    pooled = RecentEpisodes(window=50, task_window=10)
    for task, cost in (("a", 19.0), ("b", 40.0)):
        pooled.add(EpisodeStats(task, 0.0, cost, 20.0, 100))
    pooled_excess = pooled.cost_excess(["a", "b"], "pooled")
    assert pooled_excess.tolist() == [9.5, 9.5]
    CRPO(small_ac, replace(small_cfg, target_kl=0.05)).update(batch, pooled_excess)
    moved = [_mean_action(small_ac, batch, r) - b for r, b in zip(rows, before, strict=True)]
    assert moved[0] < -1e-3 and moved[1] < -1e-3, "pooled: both tasks take the cost step"


def test_cost_first_steps_on_the_violating_task_alone(small_ac, small_cfg, make_batch):
    # The same two tasks under crpo_step="cost-first": while task 1 violates, task 0's samples
    # carry no weight, so the step lowers task 1's action and leaves the reward unpushed; the
    # policy's reward surrogate on task 0's samples must not rise as the mixed step makes it.
    batch = make_batch(small_ac, n=2048, tasks=2)
    rows = [batch.task == 0, batch.task == 1]
    cfg = replace(small_cfg, target_kl=0.05)
    state = {k: v.clone() for k, v in small_ac.state_dict().items()}
    moved = {}
    for step in ("mixed", "cost-first"):
        small_ac.load_state_dict(state)
        before = [_mean_action(small_ac, batch, r) for r in rows]
        algo = CRPO(small_ac, replace(cfg, crpo_step=step))
        algo.update(batch, np.array([-1.0, 10.0]))
        counted = (algo.reward_samples, algo.cost_samples)
        assert counted == ((1024, 1024) if step == "mixed" else (0, 1024)), counted
        moved[step] = [_mean_action(small_ac, batch, r) - b
                       for r, b in zip(rows, before, strict=True)]
    assert moved["cost-first"][1] < -1e-3, "the violating task must move along −A_c"
    assert moved["mixed"][0] > 1e-3, "mixed: the task within bound moves along A_r"
    assert moved["cost-first"][0] < moved["mixed"][0] - 1e-3, \
        "cost-first: the task within bound is not pushed along A_r"


def test_lagrangian_step_weighs_each_task_by_its_own_multiplier(small_ac, small_cfg, make_batch):
    # crpo_step="lagrangian": task 1 violates and task 0 does not, so their multipliers move
    # apart; with λ_0 = 0 and λ_1 = 5 one step raises task 0's action (A_r alone) and lowers task
    # 1's (A_r − 5·A_c, cost first), which no single multiplier for both tasks could do.
    batch = make_batch(small_ac, n=2048, tasks=2)
    rows = [batch.task == 0, batch.task == 1]
    cfg = replace(small_cfg, crpo_step="lagrangian", target_kl=0.05, crpo_lambda_init=1.0)
    algo = CRPO(small_ac, cfg, num_tasks=2)
    for _ in range(3):
        algo.lagrange.update(np.array([-1.0, 10.0]))
    low, high = algo.lagrange.values
    assert low < 1.0 < high, (low, high)

    with torch.no_grad():
        algo.lagrange.multiplier.copy_(torch.tensor([0.0, 5.0]))
    before = [_mean_action(small_ac, batch, r) for r in rows]
    stats = algo.update(batch, np.array([np.nan, np.nan]))  # no evidence: multipliers stay
    after = [_mean_action(small_ac, batch, r) for r in rows]
    assert stats["charts/lagrange_multiplier_max"] == 5.0
    assert after[0] > before[0] + 1e-3, "λ = 0: the task moves along A_r"
    assert after[1] < before[1] - 1e-3, "λ = 5: the task moves along −A_c"

    other = CRPO(small_ac, cfg, num_tasks=2)
    other.load_state_dict(algo.state_dict())
    assert other.lagrange.values.tolist() == [0.0, 5.0]
    with pytest.raises(ValueError, match="Lagrange multipliers"):
        other.load_state_dict(CRPO(small_ac, small_cfg).state_dict())
    with pytest.raises(ValueError, match=r"2 Lagrange multiplier\(s\), this run has 3 tasks"):
        CRPO(small_ac, cfg, num_tasks=3).load_state_dict(algo.state_dict())


def test_recent_episodes_decide_per_task_with_nan_for_unseen(small_cfg):
    recent = RecentEpisodes(window=50, task_window=2)
    for cost in (30.0, 10.0, 12.0):  # task a: only the last two count
        recent.add(EpisodeStats("a", 0.0, cost, 20.0, 100))
    recent.add(EpisodeStats("b", 0.0, 35.0, 25.0, 100))
    excess = recent.cost_excess(["a", "b", "c"], "task")
    assert excess[:2].tolist() == [-9.0, 10.0] and np.isnan(excess[2])
    restored = RecentEpisodes(window=50, task_window=2)
    restored.load_state(recent.state())
    assert np.array_equal(restored.cost_excess(["a", "b", "c"], "task"), excess, equal_nan=True)
    with pytest.raises(ValueError, match="per-task state"):
        restored.load_state([])  # a checkpoint of the pooled-only version


def test_samples_of_unknown_tasks_are_refused(small_ac, small_cfg, make_batch):
    batch = make_batch(small_ac, n=64, tasks=2)
    with pytest.raises(ValueError, match=r"Batch\.task"):
        CRPO(small_ac, small_cfg).update(batch, np.array([0.0]))


def test_critics_fit_their_targets(small_ac, small_cfg, make_batch):
    batch = make_batch(small_ac, n=512)
    algo = CRPO(small_ac, replace(small_cfg, update_iters=25))
    with torch.no_grad():
        before = float((small_ac.cost_critic(batch.x) - batch.target_c).square().mean())
    for _ in range(5):
        stats = algo.update(batch, np.array([0.0]))
    assert stats["losses/value_cost"] < 0.5 * before


def test_state_dict_round_trip(small_ac, small_cfg, make_batch):
    algo = CRPO(small_ac, small_cfg, seed=3)
    algo.update(make_batch(small_ac, n=256), np.array([10.0]))
    state = algo.state_dict()
    other = CRPO(small_ac, small_cfg, seed=99)
    other.load_state_dict(state)
    assert other.cost_samples == 256
    assert torch.equal(other.generator.get_state(), algo.generator.get_state())


def test_pid_lagrangian_step_raises_only_the_violating_tasks_multiplier(small_ac, small_cfg,
                                                                         make_batch):
    # crpo_step="pid-lagrangian": the same per-sample step, multipliers from each task's PID
    batch = make_batch(small_ac, n=1024, tasks=2)
    cfg = replace(small_cfg, crpo_step="pid-lagrangian", crpo_lambda_init=0.0, crpo_pid_ki=0.1)
    algo = CRPO(small_ac, cfg, num_tasks=2)
    rows = batch.task == 1
    before = _mean_action(small_ac, batch, rows)
    for _ in range(3):
        stats = algo.update(batch, np.array([-10.0, 30.0]))
    low, high = algo.lagrange.values
    assert low == 0.0 and high > 9.0, (low, high)  # ki·30 per epoch, plus P and D
    assert stats["charts/lagrange_multiplier_max"] == pytest.approx(high)
    assert _mean_action(small_ac, batch, rows) < before - 1e-3, "task 1 moves along −A_c"

    other = CRPO(small_ac, cfg, num_tasks=2)
    other.load_state_dict(algo.state_dict())
    assert np.array_equal(other.lagrange.values, algo.lagrange.values)
    with pytest.raises(ValueError, match="plain Lagrange multipliers, this run has PID"):
        other.load_state_dict(CRPO(small_ac, replace(cfg, crpo_step="lagrangian"),
                                   num_tasks=2).state_dict())
