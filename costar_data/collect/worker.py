"""What one collector worker does, on either backend: deal the (task, episode) jobs, seed each
episode, run it and write it into the worker's own segment.

The local backend (``collector.py``) and the Ray backend (``ray_backend.py``) both run
:func:`collect_jobs` on their workers, so they deal, seed and record episodes the same way; this
module is what they share, and neither backend imports the other's internals.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import gymnasium
import numpy as np

import costar_data.envs  # noqa: F401  (registers the costar/* envs)
from costar_data.collect.policies import Policy, make_policy
from costar_data.collect.recipe import Recipe
from costar_data.envs import EPISODE_STEPS, env_id
from costar_data.store import EpisodeData, Store
from costar_data.tasks import TaskSpec


@dataclass(frozen=True)
class EpisodeResult:
    """What the progress display and the summary need from one finished episode."""

    task_id: str
    steps: int
    ret: float
    cost: float
    threshold: float


class WorkersLostError(RuntimeError):
    """Some workers died mid-run (process, node or connection lost); the others finished.

    Each lost worker's ``.partial`` segment holds every episode it finished
    (``costar-data recover`` salvages them).
    """

    def __init__(self, lost: list[str], workers: int) -> None:
        super().__init__(f"{len(lost)} of {workers} collector workers lost ({'; '.join(lost)})")
        self.lost = lost  # one line per lost worker: which one and why


def episode_seed(recipe_seed: int, task_index: int, episode_index: int) -> int:
    """A 32-bit seed per episode, independent of worker assignment."""
    sequence = np.random.SeedSequence([recipe_seed, task_index, episode_index])
    return int(sequence.generate_state(1)[0])


def jobs_for(recipe: Recipe) -> list[tuple[int, int]]:
    """(task index, episode index) pairs, episode-major so tasks take turns within each share."""
    n_tasks = len(recipe.task_specs())
    return [(t, e) for e in range(recipe.episodes) for t in range(n_tasks)]


def worker_shares(recipe: Recipe, jobs: list[tuple[int, int]] | None = None
                  ) -> list[list[tuple[int, int]]]:
    """Each worker's jobs: the task-interleaved job list (``jobs``, default the whole recipe)
    dealt round-robin, one share per worker (at most one worker per job); both backends deal
    work this way."""
    jobs = jobs_for(recipe) if jobs is None else jobs
    workers = max(1, min(recipe.workers, len(jobs)))
    return [jobs[w::workers] for w in range(workers)]


def run_episode(env: gymnasium.Env, policy: Policy, task: TaskSpec, seed: int,
                policy_name: str, generation: int = 0) -> EpisodeData:
    """One full episode of ``task`` with ``policy``, as the arrays the store writes."""
    obs, _ = env.reset(seed=seed, options={"task": task})
    policy.reset(np.random.default_rng(seed))
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    obs_buf = np.empty((EPISODE_STEPS + 1, obs_dim), np.float32)
    act_buf = np.empty((EPISODE_STEPS, act_dim), np.float32)
    reward, cost = np.empty(EPISODE_STEPS, np.float32), np.empty(EPISODE_STEPS, np.float32)
    terminated = np.zeros(EPISODE_STEPS, bool)
    truncated = np.zeros(EPISODE_STEPS, bool)
    obs_buf[0] = obs
    steps = 0
    observe = getattr(policy, "observe", None)  # context-conditioned policies read each step
    while True:
        action = policy.act(obs)
        obs, r, term, trunc, info = env.step(action)
        if observe is not None:
            observe(obs, r, info)
        act_buf[steps], obs_buf[steps + 1] = action, obs
        reward[steps], cost[steps] = r, info["cost"]
        terminated[steps], truncated[steps] = term, trunc
        steps += 1
        if term or trunc:
            break
    return EpisodeData(
        task_id=task.id,  # views: the buffers are this episode's own
        obs=obs_buf[:steps], action=act_buf[:steps], reward=reward[:steps],
        next_obs=obs_buf[1 : steps + 1], cost=cost[:steps],
        threshold=np.full(steps, task.threshold, np.float32),
        terminated=terminated[:steps], truncated=truncated[:steps],
        policy=policy_name, generation=generation,
    )


def collect_jobs(recipe: Recipe, jobs: Iterable[tuple[int, int]]) -> Iterator[EpisodeResult]:
    """Collect ``jobs`` into one new segment of the recipe's store (one worker's share, or the
    jobs it pulls from a shared queue).

    Yields each episode once it is written; closing the generator early closes the segment with
    the episodes finished so far.
    """
    tasks = recipe.task_specs()
    env = gymnasium.make(env_id(recipe.env), task=tasks[0])
    policy = make_policy(recipe.policy, env, recipe.env)
    store = Store(recipe.store_path, create=True)
    try:
        with store.writer(tasks=tasks, policy=recipe.policy, seed=recipe.seed,
                          recipe=json.dumps(recipe.to_dict(), sort_keys=True),
                          generation=0) as writer:
            for task_index, episode_index in jobs:
                task = tasks[task_index]
                seed = episode_seed(recipe.seed, task_index, episode_index)
                episode = run_episode(env, policy, task, seed, recipe.policy)
                writer.write_episode(episode)
                yield EpisodeResult(task.id, len(episode.reward), float(episode.reward.sum()),
                                    float(episode.cost.sum()), task.threshold)
    finally:
        env.close()
