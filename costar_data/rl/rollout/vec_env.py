"""The online loop's vector env: one task drawn from the suite per episode, same-step autoreset.

Each sub-env is wrapped in :class:`TaskSampler`, which draws the next task from the suite with
its own seeded generator on every reset and passes it as ``reset(options={"task": ...})``; this
works the same in the synchronous and the asynchronous vector env, whose internal autoresets
take no options. ``SAME_STEP`` autoreset hands back the true last observation in
``info["final_obs"]`` in the step that ends an episode, which truncation bootstrapping needs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

from costar_data.envs import env_id
from costar_data.tasks import TaskSpec

VECTOR_MODES = ("sync", "async")


class TaskSampler(gymnasium.Wrapper):
    """Draws a task uniformly from ``tasks`` at every reset that does not name one."""

    def __init__(self, env: gymnasium.Env, tasks: Sequence[TaskSpec], seed: int) -> None:
        super().__init__(env)
        if not tasks:
            raise ValueError("TaskSampler: expected at least one task")
        self.tasks = list(tasks)
        self._rng = np.random.default_rng(seed)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        options = dict(options or {})
        if options.get("task") is None:
            options["task"] = self.tasks[int(self._rng.integers(len(self.tasks)))]
        return self.env.reset(seed=seed, options=options)


def _factory(env: str, tasks: Sequence[TaskSpec], seed: int,
             max_episode_steps: int | None) -> Callable[[], gymnasium.Env]:
    def make() -> gymnasium.Env:
        inner = gymnasium.make(env_id(env), task=tasks[0], max_episode_steps=max_episode_steps)
        return TaskSampler(inner, tasks, seed)
    return make


def make_vector_env(tasks: Sequence[TaskSpec], num_envs: int, seed: int, mode: str = "sync",
                    max_episode_steps: int | None = None, first_index: int = 0) -> VectorEnv:
    """``num_envs`` copies of the suite's env, each drawing its own tasks (seed + index).

    Args:
        tasks: the suite; all of one env family.
        num_envs: N.
        seed: seeds the task draws; the loop seeds the envs' own RNGs at the first reset.
        mode: ``sync`` (one process) or ``async`` (one worker process per env).
        max_episode_steps: override the registered 1000-step limit (short smoke runs, tests).
        first_index: global index of the first env, when this vector env is one rollout
            worker's slice of a larger one: env i draws tasks as env ``first_index + i`` would.
    """
    envs = sorted({t.env for t in tasks})
    if len(envs) != 1:
        raise ValueError(f"tasks: expected one env family, got {', '.join(envs) or 'none'}")
    if mode not in VECTOR_MODES:
        raise ValueError(f"vector mode {mode!r}: expected one of {', '.join(VECTOR_MODES)}")
    if num_envs < 1:
        raise ValueError(f"envs {num_envs}: expected at least 1")
    fns = [_factory(envs[0], tasks, seed * 1000 + first_index + i, max_episode_steps)
           for i in range(num_envs)]
    if mode == "sync":
        return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    # The platform's default start method (fork on Linux): forkserver and spawn re-import the
    # main module in every worker, which under costar-finetune means torch (~400 MiB) per env.
    return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)


def make_pinned_vector_env(tasks: Sequence[TaskSpec], seed: int,
                           max_episode_steps: int | None = None) -> VectorEnv:
    """One synchronous env per entry of ``tasks``, env i always on ``tasks[i]`` (evaluation on
    fixed test tasks, all stepped together)."""
    envs = sorted({t.env for t in tasks})
    if len(envs) != 1:
        raise ValueError(f"tasks: expected one env family, got {', '.join(envs) or 'none'}")
    fns = [_factory(envs[0], [task], seed * 1000 + i, max_episode_steps)
           for i, task in enumerate(tasks)]
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)

