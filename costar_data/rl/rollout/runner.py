"""Stepping the vector env with a policy: shared by training rollouts and evaluation.

Per step: context → action → env step → the transition goes into the context window and each
env's episode; :meth:`EnvStepper.end_episodes` turns finished episodes into store records and
restarts those envs' windows. :class:`Runner` adds the epoch's rollout buffer and the store
writer on top; its ``collect`` is a generator that reports progress as it goes, so a Ray actor
can stream the same progress to the driver that a local bar shows. Time goes into the
``TIMING_BUCKETS`` that the benchmark reports.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from gymnasium.vector import VectorEnv

from costar_data.rl.episodes import EpisodeRecorder, EpisodeStats
from costar_data.rl.networks import ActorCritic, RunningNorm
from costar_data.rl.rollout.buffer import Rollout
from costar_data.rl.rollout.context import Context
from costar_data.store import EpisodeData

# Where a step's time goes: acting, env stepping, the context window and its encoder call, the
# rollout/episode buffers, and finished episodes (store writes, window resets).
TIMING_BUCKETS = ("policy", "env", "encoder", "buffers", "store")
# Rollout steps (per env) between progress reports.
PROGRESS_EVERY = 64


class EpisodeSink(Protocol):
    def write_episode(self, episode: EpisodeData) -> int: ...


def per_env_info(info: dict[str, Any], key: str, done: np.ndarray, dtype: type) -> np.ndarray:
    """``info[key]`` of the step just taken, for every env.

    With same-step autoreset, a finished env's ``info`` is its *reset* info and the step's own
    info is under ``final_info``.
    """
    out = np.zeros(done.shape[0], dtype)
    live = ~done
    if live.any():
        out[live] = info[key][live]
    if done.any():
        out[done] = info["final_info"][key][done]
    return out


@dataclass
class Transition:
    """One step of all N envs."""

    x: torch.Tensor  # [N, in_dim] normalised concat(s, context) the action was taken on
    action: np.ndarray  # [N, act_dim] sampled (or mean) action, before clipping
    logp: np.ndarray  # [N] its log-prob
    reward: np.ndarray  # [N]
    cost: np.ndarray  # [N]
    next_x: torch.Tensor  # [N, in_dim] normalised input of the true s' and its context
    terminated: np.ndarray  # [N] bool
    done: np.ndarray  # [N] bool, terminated or truncated
    info: dict[str, Any]  # the vector env's info (reset info of envs that just restarted)


class EnvStepper:
    """The running state of N envs acting with one policy.

    Args:
        envs: from ``make_vector_env`` (same-step autoreset).
        ac: the policy.
        context: z (WindowContext), [z, τ] (ZTauContext) or τ (ThresholdContext) per env.
        max_episode_steps: the envs' episode limit.
        policy: policy id written with every episode.
        update_norm: fold every step's inputs into the policy's normaliser (training only).
        epoch_norm: also fold them into this one, which holds only what this process saw (a
            ray rollout worker hands it to the learner, which merges every worker's share).
        task_index: task id → index in the suite, so each step knows its task's constraint
            (training; evaluation needs none).
        budget_low, budget_seed: training with ``--budget-low``: each episode's budget (the
            context's and Sauté's) starts at τ·u, u ~ U[budget_low, 1] (``EpisodeRecorder``).
    """

    def __init__(self, envs: VectorEnv, ac: ActorCritic, context: Context,
                 max_episode_steps: int, policy: str, update_norm: bool = False,
                 epoch_norm: RunningNorm | None = None,
                 task_index: Mapping[str, int] | None = None, budget_low: float = 1.0,
                 budget_seed: int | None = None) -> None:
        self.envs, self.ac, self.context = envs, ac, context
        self.update_norm = update_norm
        self.epoch_norm = epoch_norm
        obs_dim = envs.single_observation_space.shape[0]
        act_dim = envs.single_action_space.shape[0]
        self.recorder = EpisodeRecorder(envs.num_envs, obs_dim, act_dim, max_episode_steps, policy,
                                        task_index, budget_low, budget_seed)
        self.low = envs.single_action_space.low
        self.high = envs.single_action_space.high
        self.obs = np.zeros((envs.num_envs, obs_dim), np.float32)
        self.timings = dict.fromkeys(TIMING_BUCKETS, 0.0)

    def reset(self, seed: int) -> None:
        """Start every env on a fresh episode of a drawn task."""
        obs, info = self.envs.reset(seed=seed)
        self.obs = obs.astype(np.float32)
        self.recorder.start(np.ones(self.envs.num_envs, bool), info["task_id"])
        self.context.begin(self.recorder.budgets())

    def step(self, deterministic: bool = False,
             generator: torch.Generator | None = None) -> Transition:
        """Act, step the envs, and record the transition in the windows and episodes;
        ``generator`` draws the action noise (the global torch RNG when None)."""
        clock, timings = time.perf_counter, self.timings
        t0 = clock()
        raw = torch.cat([torch.from_numpy(self.obs), self.context.value()], dim=-1)
        if self.update_norm:  # statistics first, so even the first step acts on normalised input
            self.ac.norm.update(raw)
            if self.epoch_norm is not None:
                self.epoch_norm.update(raw)
        x = self.ac.norm(raw)
        action, logp = self.ac.act(x, deterministic, generator)
        action_np = action.numpy()
        executed = np.clip(action_np, self.low, self.high)
        t1 = clock()
        next_obs, reward, terminated, truncated, info = self.envs.step(executed)
        done = terminated | truncated
        true_next = next_obs.astype(np.float32)
        if done.any():
            true_next[done] = np.stack(info["final_obs"][done])
        cost = per_env_info(info, "cost", done, np.float32)
        t2 = clock()
        self.context.observe(self.obs, executed, reward, true_next, cost,
                             self.recorder.thresholds())
        next_x = self.ac.inputs(torch.from_numpy(true_next), self.context.value())
        t3 = clock()
        self.recorder.record(self.obs, executed, reward, true_next, cost, terminated, truncated)
        step = Transition(x, action_np, logp.numpy(), reward, cost, next_x, terminated, done,
                          info)
        self.obs = next_obs.astype(np.float32)
        timings["policy"] += t1 - t0
        timings["env"] += t2 - t1
        timings["encoder"] += t3 - t2
        timings["buffers"] += clock() - t3
        return step

    def end_episodes(self, step: Transition, generation: int) -> list[tuple[int, EpisodeData,
                                                                          EpisodeStats]]:
        """Finished episodes of ``step`` as (env index, store record, totals); restarts them."""
        if not step.done.any():
            return []
        envs = np.flatnonzero(step.done)
        finished = self.recorder.finish(step.done, generation)
        self.recorder.start(step.done, step.info["task_id"])
        self.context.end_episodes(step.done, self.recorder.budgets())
        return [(int(i), data, stats) for i, (data, stats) in zip(envs, finished, strict=True)]


def run_quota(stepper: EnvStepper, quota: np.ndarray, seed: int, stochastic: bool,
              on_episode: Callable[[int, EpisodeData, EpisodeStats], None]) -> None:
    """Evaluation: step until env i has finished ``quota[i]`` episodes (given up front, so envs
    whose episodes end early do not bias a mean towards short episodes); ``on_episode`` gets
    each counted one. Acts with the mean action unless ``stochastic``; sampled actions draw
    from a generator seeded with ``seed``, so a stochastic evaluation repeats exactly."""
    quota = np.array(quota, np.int64)
    stepper.reset(seed)
    noise = torch.Generator().manual_seed(seed) if stochastic else None
    while (quota > 0).any():
        step = stepper.step(deterministic=not stochastic, generator=noise)
        for i, data, stats in stepper.end_episodes(step, generation=0):
            if quota[i] > 0:
                quota[i] -= 1
                on_episode(i, data, stats)
    stepper.context.settle()


@dataclass(frozen=True)
class SauteShaping:
    """``--reward-shaping saute``'s settings: what a step is worth once the budget is gone."""

    unsafe_reward: float = 0.0  # every overspent step's reward (Sauté's constant)
    overspent_cost: float = 0.0  # minus this times the step's cost (0: Sauté's as published)


def saute_reward(reward: np.ndarray, budget_left: np.ndarray, cost: np.ndarray,
                 shaping: SauteShaping) -> np.ndarray:
    """Sauté RL's reshaped reward (Sootla et al. 2022): the step's reward while the episode's
    budget, this step's cost taken off, is not overspent (``budget_left`` ≥ 0), else
    ``unsafe_reward``. Reward earned after the budget is gone is worth nothing, so the value of a
    state depends on the budget left and spending it early costs the rest of the episode's
    reward; the per-task multiplier alone trades r − λ·c, the same at any budget.

    With a constant unsafe reward nothing an overspent policy does changes its return, and on
    PointGoal it then spent faster (benchmarks/results/overspend-PointGoal-4m.md);
    ``overspent_cost`` takes that much reward off per unit of cost after the budget is gone."""
    overspent = np.float32(shaping.unsafe_reward) - np.float32(shaping.overspent_cost) * cost
    return np.where(budget_left >= 0.0, reward, overspent).astype(np.float32)


class Runner:
    """Training rollouts: an ``EnvStepper`` filling the epoch's ``Rollout`` buffer.

    Args:
        stepper: the envs and the policy.
        rollout: the epoch's buffer.
        shaping: None, the buffer gets the env's reward; else Sauté's reshaped reward
            (``saute_reward``, ``--reward-shaping saute``). The store and the episode totals keep
            the env's reward.
    """

    def __init__(self, stepper: EnvStepper, rollout: Rollout,
                 shaping: SauteShaping | None = None) -> None:
        self.stepper, self.rollout = stepper, rollout
        self.shaping = shaping

    def take_timings(self) -> dict[str, float]:
        """Seconds per bucket since the last call."""
        out = self.stepper.timings
        self.stepper.timings = dict.fromkeys(TIMING_BUCKETS, 0.0)
        return out

    def collect(self, writer: EpisodeSink,
                generation: int) -> Generator[int, None, list[EpisodeStats]]:
        """Fill the rollout buffer; every episode that ends is written to ``writer``.

        Yields the env steps (over all envs) taken since the previous yield, every
        ``PROGRESS_EVERY`` steps; returns the finished episodes' totals.
        """
        finished: list[EpisodeStats] = []
        num_envs = self.stepper.envs.num_envs
        recorder = self.stepper.recorder
        for t in range(self.rollout.steps):
            task = recorder.task_indices.copy()  # the task this step belongs to (before restarts)
            step = self.stepper.step()
            t0 = time.perf_counter()
            reward = step.reward if self.shaping is None else saute_reward(
                step.reward, recorder.budget_left(), step.cost, self.shaping)
            self.rollout.add(t, x=step.x.numpy(), action=step.action, logp=step.logp,
                             reward=reward, cost=step.cost, next_x=step.next_x.numpy(),
                             terminated=step.terminated, ended=step.done, task=task)
            t1 = time.perf_counter()
            for _, data, stats in self.stepper.end_episodes(step, generation):
                writer.write_episode(data)
                finished.append(stats)
            self.stepper.timings["buffers"] += t1 - t0
            self.stepper.timings["store"] += time.perf_counter() - t1
            if (t + 1) % PROGRESS_EVERY == 0:
                yield PROGRESS_EVERY * num_envs
        self.stepper.context.settle()  # the update and finetuning come next
        if self.rollout.steps % PROGRESS_EVERY:
            yield (self.rollout.steps % PROGRESS_EVERY) * num_envs
        return finished
