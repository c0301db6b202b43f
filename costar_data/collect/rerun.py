"""Collecting a recipe into a store that may already hold some of its episodes.

An episode of a recipe is the job (task index, episode index): its seed is
``episode_seed(recipe seed, task index, episode index)``, and its first observation is what
``env.reset(seed)`` returns, whatever the policy then does. So the store's episodes of this recipe
are found exactly, without trusting counts: episodes of segments collected with the same env,
policy and seed whose first observation is the reset observation of one of the recipe's jobs. A
run collects only the jobs the store does not hold, so re-running a recipe (or an interrupted
run) never duplicates data and a finished one is a no-op; ``add=True`` plans ``episodes`` more
per task, the next episode indices the store does not hold (new seeds, so new data).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import gymnasium
import numpy as np

from costar_data.collect.recipe import Recipe
from costar_data.collect.worker import episode_seed
from costar_data.envs import env_id
from costar_data.store import Store
from costar_data.store.catalog import SEGMENTS_DIR, SegmentEntry


@dataclass(frozen=True)
class Plan:
    """The jobs a run will do, and how many of the recipe's episodes the store already holds."""

    jobs: list[tuple[int, int]]  # (task index, episode index), episode-major
    held: int  # episodes of this recipe (same env, policy, seed and jobs) already stored

    def describe(self, recipe: Recipe, add: bool) -> str:
        """One line for the user: what is there and what this run does about it."""
        n_tasks = len(recipe.task_specs())
        wanted = recipe.episodes * n_tasks
        where = f"{recipe.store_path} already holds"
        if not self.jobs:
            return (f"{where} all {self.held} episodes of this recipe ({recipe.episodes} per "
                    f"task of {n_tasks}, policy {recipe.policy}, seed {recipe.seed}); nothing "
                    f"collected (--add collects {recipe.episodes} more per task)")
        if add:
            return (f"{where} {self.held} episodes of this recipe; --add collects "
                    f"{len(self.jobs)} more ({recipe.episodes} per task, new episode seeds)")
        return (f"{where} {wanted - len(self.jobs)} of this recipe's {wanted} episodes; "
                f"collecting the {len(self.jobs)} missing")


def plan(recipe: Recipe, add: bool = False) -> Plan:
    """The jobs of ``recipe`` its store does not hold yet (``add``: ``episodes`` more per task).

    Raises:
        StoreError: the store exists but cannot be read (a damaged segment, say).
    """
    if not (recipe.store_path / SEGMENTS_DIR).is_dir():
        return Plan(_episode_major(recipe.episodes, len(recipe.task_specs())), 0)
    store = Store(recipe.store_path)
    segments = [name for name, entry in store.catalog().segments.items()
                if _same_collection(entry, recipe)]
    stored = _first_observations(store, segments) if segments else {}
    tasks = recipe.task_specs()
    jobs: list[tuple[int, int]] = []
    held = 0
    env = gymnasium.make(env_id(recipe.env), task=tasks[0]) if stored else None
    try:
        for t, task in enumerate(tasks):
            firsts = stored.get(task.id, set())
            todo: list[int] = []
            e = 0
            while (len(todo) < recipe.episodes) if add else (e < recipe.episodes):
                if env is not None and firsts and _reset_obs(env, task, recipe, t, e) in firsts:
                    held += 1
                else:
                    todo.append(e)
                e += 1
            jobs += [(t, e) for e in todo]
    finally:
        if env is not None:
            env.close()
    return Plan(sorted(jobs, key=lambda job: (job[1], job[0])), held)


def _episode_major(episodes: int, n_tasks: int) -> list[tuple[int, int]]:
    return [(t, e) for e in range(episodes) for t in range(n_tasks)]


def _same_collection(entry: SegmentEntry, recipe: Recipe) -> bool:
    """Written by a collection of this env with this policy and seed (worker count, backend,
    store path and episode count do not change which episode a job is)."""
    meta = entry.metadata
    try:
        env = json.loads(meta.get("recipe") or "{}").get("env")
    except (ValueError, AttributeError):
        return False
    return (env == recipe.env and meta.get("policy") == recipe.policy
            and meta.get("seed") == str(recipe.seed) and meta.get("generation") == "0")


def _first_observations(store: Store, segments: list[str]) -> dict[str, set[bytes]]:
    """The first observation (float32 bytes) of every episode of ``segments``, per task."""
    rows = store.episodes(segments=segments)
    if rows.num_rows == 0:
        return {}
    data = store.load(fields=["obs"], segments=segments)
    task_of_row = dict(zip(rows.column("row").to_pylist(), rows.column("task").to_pylist(),
                           strict=True))
    out: dict[str, set[bytes]] = {}
    starts = np.flatnonzero(data["t"] == 0)
    for i in starts:
        out.setdefault(task_of_row[int(data["episode"][i])], set()).add(data["obs"][i].tobytes())
    return out


def _reset_obs(env: gymnasium.Env, task: object, recipe: Recipe, t: int, e: int) -> bytes:
    obs, _ = env.reset(seed=episode_seed(recipe.seed, t, e), options={"task": task})
    return np.asarray(obs, np.float32).tobytes()
