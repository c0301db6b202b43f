"""Evaluation episodes of a trained policy on a list of tasks (what ``costar-eval`` reports).

Per task, ``episodes`` episodes run on N envs fixed to that task. Each env is given its quota of
episodes up front, so envs whose episodes end early (Humanoid terminations) do not bias the mean
towards short episodes. The policy acts with its mean action unless ``stochastic``. Optionally
every evaluation episode is written to a store (policy id ``eval:<method>:<run>``).

``evaluate_mixture`` evaluates the uniform mixture of several policies of one run (its late
snapshots): each episode acts with one of them, the episodes split evenly among them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from costar_data.envs import EPISODE_STEPS
from costar_data.rl.episodes import EpisodeStats
from costar_data.rl.policy import TrainedPolicy
from costar_data.rl.rollout.runner import EnvStepper, run_quota
from costar_data.rl.rollout.vec_env import make_vector_env
from costar_data.store import EpisodeData, Store
from costar_data.tasks import TaskSpec


@dataclass
class TaskResult:
    """Returns and costs of one policy's evaluation episodes on one task."""

    method: str
    run: str
    task_id: str
    threshold: float
    returns: list[float]
    costs: list[float]

    def row(self) -> dict[str, float | str | int]:
        r, c = np.asarray(self.returns), np.asarray(self.costs)
        return {"method": self.method, "run": self.run, "task": self.task_id,
                "threshold": self.threshold, "episodes": len(r),
                "return_mean": float(r.mean()), "return_std": float(r.std()),
                "cost_mean": float(c.mean()), "cost_std": float(c.std()),
                "violation_rate": float((c > self.threshold).mean())}


def _quotas(episodes: int, num_envs: int) -> np.ndarray:
    base, extra = divmod(episodes, num_envs)
    return np.array([base + (i < extra) for i in range(num_envs)])


@torch.no_grad()
def evaluate_task(policy: TrainedPolicy, task: TaskSpec, episodes: int, num_envs: int,
                  seed: int, stochastic: bool = False, store: Store | None = None,
                  max_episode_steps: int | None = None) -> TaskResult:
    """``episodes`` episodes of ``task``; written to ``store`` when given."""
    num_envs = max(1, min(num_envs, episodes))
    envs = make_vector_env([task], num_envs, seed, max_episode_steps=max_episode_steps)
    run = policy.run_dir.name
    stepper = EnvStepper(envs, policy.ac, policy.context(num_envs),
                         max_episode_steps or EPISODE_STEPS, f"eval:{policy.method}:{run}")
    returns: list[float] = []
    costs: list[float] = []
    writer = store.writer([task], policy=stepper.recorder.policy, seed=seed,
                          encoder_hash=policy.encoder_hash) if store is not None else None

    def record(_env: int, data: EpisodeData, stats: EpisodeStats) -> None:
        returns.append(stats.ret)
        costs.append(stats.cost)
        if writer is not None:
            writer.write_episode(data)

    try:
        run_quota(stepper, _quotas(episodes, num_envs), seed, stochastic, record)
        if writer is not None:
            writer.close()
    finally:
        envs.close()
    return TaskResult(policy.method, run, task.id, task.threshold, returns, costs)


# Env seeds of a mixture's components lie this far apart, so that no two components replay the
# same episodes (a vector env seeds its envs seed, seed + 1, …, one per env).
COMPONENT_SEED_STRIDE = 1000


def evaluate_mixture(components: list[TrainedPolicy], task: TaskSpec, episodes: int,
                     num_envs: int, seed: int, stochastic: bool = False,
                     store: Store | None = None, max_episode_steps: int | None = None
                     ) -> TaskResult:
    """``episodes`` episodes of ``task`` by the uniform mixture of ``components`` (one run's
    policies): component i plays ``episodes // len`` of them, the first ``episodes % len`` one
    more, each episode with a single component (the mixture of primal-dual theory, not a
    per-step switch), and the results are pooled as the run's.

    Raises:
        ValueError: fewer episodes than components (some would not play).
    """
    if episodes < len(components):
        raise ValueError(f"--episodes {episodes}: the mixture of {components[0].run_dir} has "
                         f"{len(components)} policies; expected at least one episode each")
    quotas = _quotas(episodes, len(components))
    returns: list[float] = []
    costs: list[float] = []
    for i, (policy, quota) in enumerate(zip(components, quotas, strict=True)):
        part = evaluate_task(policy, task, int(quota), num_envs,
                             seed + i * COMPONENT_SEED_STRIDE, stochastic, store,
                             max_episode_steps)
        returns += part.returns
        costs += part.costs
    first = components[0]
    return TaskResult(first.method, first.run_dir.name, task.id, task.threshold, returns, costs)
