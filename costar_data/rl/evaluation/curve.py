"""The evaluation curve of a run: the deterministic policy on fixed test tasks, every few epochs.

The training curve (``charts/ep_*``) pools the stochastic rollouts of every task the suite
draws; the paper's Fig. 2 curves are of test tasks. Every ``eval_every`` epochs (and after the
last) the loop runs one episode per test task and episode slot with the mean action, all in one
synchronous vector env (env i pinned to its task), and logs the means as ``eval/return``,
``eval/cost`` and ``eval/violation_rate`` (NaN on other epochs). Test tasks: the env's ``train``
suite drawn with ``EVAL_SEED`` (τ ~ U[20, 30], other values than a training seed draws), so the
curve is comparable across runs and seeds. Nothing is written to the store.
"""

from __future__ import annotations

import numpy as np
import torch

from costar_data.envs import EPISODE_STEPS
from costar_data.rl.episodes import EpisodeStats
from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.context import DEFAULT_CONTEXT, ContextOptions, make_context
from costar_data.rl.rollout.runner import EnvStepper, run_quota
from costar_data.rl.rollout.vec_env import make_pinned_vector_env
from costar_data.tasks import TaskSpec, suite

EVAL_SEED = 12345
EVAL_COLUMNS = ("eval/return", "eval/cost", "eval/violation_rate")


def curve_tasks(env: str, count: int) -> list[TaskSpec]:
    """The fixed test tasks of the curve: ``count`` τ of the train range, drawn with EVAL_SEED."""
    return suite("train", env, seed=EVAL_SEED, n_tasks=count)


@torch.no_grad()
def evaluate_curve_point(ac: ActorCritic, encoder: object | None, tasks: list[TaskSpec],
                         episodes: int, seed: int,
                         max_episode_steps: int | None = None,
                         options: ContextOptions = DEFAULT_CONTEXT) -> dict[str, float]:
    """Means over ``episodes`` deterministic episodes of each task (the normaliser is read,
    not updated), with the context as the run computes it (``options``)."""
    pinned = [task for task in tasks for _ in range(episodes)]
    envs = make_pinned_vector_env(pinned, seed, max_episode_steps)
    context = make_context(len(pinned), encoder, options)  # type: ignore[arg-type]
    stepper = EnvStepper(envs, ac, context, max_episode_steps or EPISODE_STEPS, "eval-curve")
    finished: list[EpisodeStats] = []
    try:
        run_quota(stepper, np.ones(len(pinned), np.int64), seed, False,
                  lambda _i, _data, stats: finished.append(stats))
    finally:
        envs.close()
    return {"eval/return": float(np.mean([e.ret for e in finished])),
            "eval/cost": float(np.mean([e.cost for e in finished])),
            "eval/violation_rate": float(np.mean([e.violated for e in finished]))}
