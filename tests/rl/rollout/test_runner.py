"""A real rollout (PointGoal, τ context): buffers, normaliser, episodes and the batch agree."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from costar_data.rl.config import RLConfig
from costar_data.rl.networks import ActorCritic, GaussianActor
from costar_data.rl.rollout.buffer import Rollout
from costar_data.rl.rollout.context import BudgetContext, BudgetRateContext, ThresholdContext
from costar_data.rl.rollout.runner import EnvStepper, Runner, SauteShaping
from costar_data.rl.rollout.vec_env import make_vector_env
from costar_data.tasks import suite


class _Sink:
    def __init__(self) -> None:
        self.episodes = []

    def write_episode(self, episode) -> int:
        self.episodes.append(episode)
        return len(self.episodes) - 1


def test_rollout_batch_matches_what_the_policy_did():
    torch.manual_seed(0)
    tasks = suite("train", "PointGoal")[:3]
    envs = make_vector_env(tasks, 3, seed=1, max_episode_steps=40)
    cfg = RLConfig(hidden_sizes=(16,))
    ac = ActorCritic(44, 1, 2, cfg)
    stepper = EnvStepper(envs, ac, ThresholdContext(3), 40, "test", update_norm=True)
    stepper.reset(seed=1)
    runner = Runner(stepper, Rollout(100, 3, 45, 2))
    sink = _Sink()
    steps, progress = runner.collect(sink, generation=1), []
    while True:  # a generator: progress (env steps) as it goes, the episodes' totals at the end
        try:
            progress.append(next(steps))
        except StopIteration as stop:
            finished = stop.value
            break
    envs.close()

    # 100 steps × 3 envs with 40-step episodes: 2 whole episodes per env were written
    assert len(finished) == len(sink.episodes) == 6
    assert {e.steps for e in sink.episodes} == {40}
    assert all(e.truncated[-1] and not e.truncated[:-1].any() for e in sink.episodes)
    assert {e.task_id for e in sink.episodes} <= {t.id for t in tasks}
    for e in sink.episodes:  # stored next_obs is the true last observation, not a reset one
        np.testing.assert_array_equal(e.obs[1:], e.next_obs[:-1])
    assert float(ac.norm.count) == 300  # updated at every step with every env's input
    assert progress == [64 * 3, 36 * 3]  # every 64 steps, then the rest

    rollout = runner.rollout
    ended = rollout.ended.sum(axis=0)
    assert ended.tolist() == [2, 2, 2]
    batch = rollout.batch(ac, cfg)
    with torch.no_grad():
        logp = GaussianActor.log_prob(ac.actor(batch.x), batch.action)
    torch.testing.assert_close(logp, batch.logp, rtol=1e-5, atol=1e-5)
    adv = batch.adv_r
    assert abs(float(adv.mean())) < 1e-5 and abs(float(adv.std(unbiased=False)) - 1) < 1e-4
    # every stored input is normalised, the first step's too: τ (raw 20-30) is not seen raw
    assert float(batch.x[:, -1].abs().max()) < 5.0


def test_budget_input_is_each_episodes_tau_less_its_cost_so_far():
    """What the policy acts on with ``--threshold-input budget``, on real PointGoal steps."""
    torch.manual_seed(0)
    tasks = suite("train", "PointGoal")[:3]
    envs = make_vector_env(tasks, 3, seed=1, max_episode_steps=100)  # seed 1: a hazard by step 80
    ac = ActorCritic(44, 1, 2, RLConfig(hidden_sizes=(16,), obs_normalize=False))
    stepper = EnvStepper(envs, ac, BudgetContext(3), 100, "test", update_norm=False)
    stepper.reset(seed=1)
    budget = stepper.recorder.thresholds().copy()
    spent, ended = 0.0, 0
    for _ in range(200):
        step = stepper.step()
        np.testing.assert_allclose(step.x[:, -1].numpy(), budget, rtol=1e-6)
        budget -= step.cost
        # s' of the step (what a truncated episode bootstraps from) has the cost taken off
        np.testing.assert_allclose(step.next_x[:, -1].numpy(), budget, rtol=1e-6)
        spent += float(step.cost.sum())
        ended += len(stepper.end_episodes(step, generation=1))
        budget[step.done] = stepper.recorder.thresholds()[step.done]
    envs.close()
    assert spent > 0 and ended == 6  # costs were paid, and budgets reset at every episode end


def test_budget_rate_input_is_the_budget_per_step_left_on_real_steps():
    """``--threshold-input budget-rate`` on real PointGoal steps: (τ − cost so far) · T / (T − t)
    before each step and after it (s'), starting again at τ when an episode ends."""
    torch.manual_seed(0)
    envs = make_vector_env(suite("train", "PointGoal")[:3], 3, seed=1, max_episode_steps=100)
    ac = ActorCritic(44, 1, 2, RLConfig(hidden_sizes=(16,), obs_normalize=False))
    stepper = EnvStepper(envs, ac, BudgetRateContext(3, 100), 100, "test", update_norm=False)
    stepper.reset(seed=1)
    budget = stepper.recorder.thresholds().copy()
    t = np.zeros(3)
    spent = 0.0

    def stretch() -> np.ndarray:
        return 100 / np.maximum(100 - t, 10)  # capped for the episode's last tenth

    for _ in range(200):
        step = stepper.step()
        np.testing.assert_allclose(step.x[:, -1].numpy(), budget * stretch(), rtol=1e-5)
        budget -= step.cost
        t += 1
        np.testing.assert_allclose(step.next_x[:, -1].numpy(), budget * stretch(), rtol=1e-5)
        spent += float(step.cost.sum())
        stepper.end_episodes(step, generation=1)
        budget[step.done] = stepper.recorder.thresholds()[step.done]
        t[step.done] = 0
    envs.close()
    assert spent > 0


def test_saute_reward_is_the_envs_until_the_budget_is_overspent():
    """``--reward-shaping saute``: the buffer's reward, step by step on real PointGoal episodes,
    is the env's while the episode's cost so far is within τ and, after, the unsafe reward less
    ``overspent_cost`` times the step's cost; the store keeps the env's reward."""
    torch.manual_seed(0)
    tasks = [replace(t, threshold=1.0) for t in suite("train", "PointGoal")[:3]]  # soon spent
    envs = make_vector_env(tasks, 3, seed=1, max_episode_steps=100)
    ac = ActorCritic(44, 1, 2, RLConfig(hidden_sizes=(16,)))
    stepper = EnvStepper(envs, ac, BudgetContext(3), 100, "test", update_norm=True)
    stepper.reset(seed=1)
    runner = Runner(stepper, Rollout(200, 3, 45, 2), SauteShaping(-0.5, overspent_cost=2.0))
    sink = _Sink()
    for _ in runner.collect(sink, generation=1):
        pass
    envs.close()

    assert len(sink.episodes) == 6  # each env's two episodes, envs in order at t = 99 and 199
    overspent, costly = 0, 0
    for env in range(3):
        episodes = (sink.episodes[env], sink.episodes[3 + env])
        reward = np.concatenate([e.reward for e in episodes])
        cost = np.concatenate([e.cost for e in episodes])
        spent = np.concatenate([np.cumsum(e.cost) for e in episodes])  # this step's included
        within = spent <= 1.0
        np.testing.assert_allclose(runner.rollout.reward[:, env],
                                   np.where(within, reward, -0.5 - 2.0 * cost), rtol=1e-6)
        overspent += int((~within).sum())
        costly += int((cost[~within] > 0).sum())
        assert not np.any(reward[~within] == -0.5)  # the store has the env's reward
    assert 0 < overspent < 600 and costly > 0  # both branches, and cost after overspending


def test_drawn_budgets_start_the_budget_input_and_saute_below_tau():
    """``--budget-low 0.3``: every episode of real PointGoal envs starts its budget input and
    Sauté's budget at its own draw from τ·[0.3, 1], drawn again when an episode ends; the
    recorded τ stays the task's, and at 1 the budget is τ (what evaluation acts on)."""
    torch.manual_seed(0)
    tasks = suite("train", "PointGoal")[:3]
    envs = make_vector_env(tasks, 3, seed=1, max_episode_steps=20)
    ac = ActorCritic(44, 1, 2, RLConfig(hidden_sizes=(16,)))
    stepper = EnvStepper(envs, ac, BudgetContext(3), 20, "test", budget_low=0.3, budget_seed=4)
    stepper.reset(seed=1)
    recorder = stepper.recorder
    budget, starts = recorder.budgets().astype(np.float64), []
    for _ in range(100):
        step = stepper.step()
        np.testing.assert_allclose(step.x[:, -1].numpy(), budget, rtol=1e-5)
        budget -= step.cost
        np.testing.assert_allclose(recorder.budget_left(), budget, rtol=1e-5)  # Sauté's
        stepper.end_episodes(step, generation=1)
        starts.append(recorder.budgets()[step.done] / recorder.thresholds()[step.done])
        budget[step.done] = recorder.budgets()[step.done]
    envs.close()
    drawn = np.concatenate(starts)
    assert len(drawn) == 15 and np.all((drawn >= 0.3) & (drawn <= 1.0))
    assert drawn.std() > 0.1  # a draw per episode, not one per env
    assert {t.id for t in recorder.tasks} <= {t.id for t in tasks}
    evaluation = EnvStepper(make_vector_env(tasks, 3, seed=1), ac, BudgetContext(3), 1000, "e")
    evaluation.reset(seed=1)
    np.testing.assert_array_equal(evaluation.recorder.budgets(), evaluation.recorder.thresholds())
    evaluation.envs.close()
    with pytest.raises(ValueError, match=r"budget_low 1\.5: expected a fraction of τ in \[0, 1\]"):
        EnvStepper(envs, ac, BudgetContext(3), 20, "test", budget_low=1.5)
