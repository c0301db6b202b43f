"""One epoch's rollout buffer and its conversion into a training ``Batch``.

The buffer holds the *normalised* network inputs the rollout acted on (see ``RunningNorm``).
Values are computed after the rollout in two batched critic passes, V(x) and V(x'), instead of
once per step: cheaper, and V(s') is then right for every step, including the true last
observation of a truncated episode and the step the rollout cuts.
"""

from __future__ import annotations

import numpy as np
import torch

from costar_data.rl.algos.batch import Batch, center, standardize
from costar_data.rl.algos.gae import gae
from costar_data.rl.config import RLConfig
from costar_data.rl.networks import ActorCritic

_ARRAYS = ("x", "action", "logp", "reward", "cost", "next_x", "terminated", "ended", "task")


class Rollout:
    """``[T, N]`` arrays of one epoch (T steps of N envs), filled one step at a time."""

    def __init__(self, steps: int, num_envs: int, in_dim: int, act_dim: int) -> None:
        self.steps, self.num_envs = steps, num_envs
        shape = (steps, num_envs)
        self.x = np.zeros((*shape, in_dim), np.float32)  # normalised concat(s, context)
        self.action = np.zeros((*shape, act_dim), np.float32)  # sampled, before clipping
        self.logp = np.zeros(shape, np.float32)
        self.reward = np.zeros(shape, np.float32)
        self.cost = np.zeros(shape, np.float32)
        self.next_x = np.zeros_like(self.x)  # normalised input of the true s' and its context
        self.terminated = np.zeros(shape, bool)
        self.ended = np.zeros(shape, bool)  # terminated or truncated
        self.task = np.zeros(shape, np.int64)  # index of the step's task in the suite

    @classmethod
    def concat(cls, parts: list[Rollout]) -> Rollout:
        """One ``[T, ΣN]`` buffer from rollout workers' ``[T, N_w]`` ones (env axis)."""
        if len({p.steps for p in parts}) != 1:
            raise ValueError("Rollout.concat: every part must have the same number of steps")
        if len(parts) == 1:
            return parts[0]
        out = cls.__new__(cls)
        out.steps, out.num_envs = parts[0].steps, sum(p.num_envs for p in parts)
        for name in _ARRAYS:
            setattr(out, name, np.concatenate([getattr(p, name) for p in parts], axis=1))
        return out

    def add(self, t: int, *, x: np.ndarray, action: np.ndarray, logp: np.ndarray,
            reward: np.ndarray, cost: np.ndarray, next_x: np.ndarray, terminated: np.ndarray,
            ended: np.ndarray, task: np.ndarray) -> None:
        """Store step ``t`` of all envs."""
        self.x[t], self.action[t], self.logp[t] = x, action, logp
        self.reward[t], self.cost[t], self.next_x[t] = reward, cost, next_x
        self.terminated[t], self.ended[t], self.task[t] = terminated, ended, task

    @torch.no_grad()
    def batch(self, ac: ActorCritic, cfg: RLConfig) -> Batch:
        """GAE for reward and cost with the current critics, flattened into a ``Batch``."""
        flat = self.steps * self.num_envs
        x = torch.from_numpy(self.x.reshape(flat, -1))
        x_next = torch.from_numpy(self.next_x.reshape(flat, -1))
        shape = (self.steps, self.num_envs)
        adv, ret = {}, {}
        for name, critic, signal, gamma, lam in (
            ("r", ac.reward_critic, self.reward, cfg.gamma, cfg.lam),
            ("c", ac.cost_critic, self.cost, cfg.cost_gamma, cfg.lam_c),
        ):
            values = critic(x).numpy().reshape(shape)
            next_values = critic(x_next).numpy().reshape(shape)
            a, r = gae(signal, values, next_values, self.terminated, self.ended, gamma, lam)
            adv[name] = torch.from_numpy(a.reshape(flat))
            ret[name] = torch.from_numpy(r.reshape(flat))
        return Batch(
            x=x,
            action=torch.from_numpy(self.action.reshape(flat, -1)),
            logp=torch.from_numpy(self.logp.reshape(flat)),
            adv_r=standardize(adv["r"]) if cfg.standardize_reward_adv else adv["r"],
            adv_c=center(adv["c"]) if cfg.center_cost_adv else adv["c"],
            target_r=ret["r"],
            target_c=ret["c"],
            task=torch.from_numpy(self.task.reshape(flat)),
        )
