"""Export a store as a Minari dataset, for offline-RL users who load data with ``minari``.

``costar-data export STORE costar/PointGoal/example-v0 --format minari`` writes the dataset under
Minari's own root (``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``), so that
``minari.load_dataset("costar/PointGoal/example-v0")`` opens it. The layout follows Minari's
conventions, as its own ``DataCollector`` records episodes:

- ``observations`` has ``steps + 1`` rows: the store's ``obs`` and the last ``next_obs`` (the
  export checks that ``next_obs[t] == obs[t + 1]``, so nothing is lost);
- ``infos`` arrays have ``steps + 1`` entries, the first from the reset: ``infos["cost"][t + 1]``
  is the cost of step ``t`` (0 at the reset), ``infos["threshold"]`` is τ and
  ``infos["task_id"]`` the task id (UTF-8 strings, read back as bytes) at every entry;
- the observation and action spaces are the env's (``costar/<Env>-v0``), its ``EnvSpec`` is
  kept (with ``task`` when one task is exported), so after ``import costar_data``
  ``dataset.recover_environment()`` works; each episode's metadata holds its task id, policy,
  generation and row in ``Store.episodes()``.

One Minari dataset has one pair of spaces, so the tasks exported must share an env family.
The dataset is written aside and renamed into place; an existing id is refused (Minari does not
overwrite datasets either). Needs the optional extra: ``pip install "costar_data[minari]"``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from costar_data import __version__
from costar_data.envs import env_id
from costar_data.store.errors import StoreError
from costar_data.store.reader import Store
from costar_data.store.records import EpisodeData

_INSTALL = 'pip install "costar_data[minari]"'


def _minari() -> Any:
    try:
        import minari
        from minari.dataset._storages import hdf5_storage  # noqa: F401 - needs h5py
    except ImportError as exc:
        raise StoreError(f"--format minari needs the minari package ({exc}); {_INSTALL}",
                         None) from None
    return minari


def _spaces(env: str, task: str | None, obs_dim: int, act_dim: int
            ) -> tuple[gymnasium.Space, gymnasium.Space, gymnasium.envs.registration.EnvSpec]:
    """The env's spaces and spec (made once, closed at once); dims must match the store's."""
    made = gymnasium.make(env_id(env), **({"task": task} if task else {}))
    try:
        obs_space, act_space, spec = made.observation_space, made.action_space, made.spec
    finally:
        made.close()
    if obs_space.shape != (obs_dim,) or act_space.shape != (act_dim,):
        raise StoreError(f"{env} today has observation {obs_space.shape} and action "
                         f"{act_space.shape}; the store holds ({obs_dim},) and ({act_dim},)", None)
    assert spec is not None
    return obs_space, act_space, spec


def _buffer(minari: Any, episode: EpisodeData) -> Any:
    if not np.array_equal(episode.next_obs[:-1], episode.obs[1:]):
        raise StoreError(f"an episode of {episode.task_id} has next_obs[t] != obs[t + 1]; "
                         f"Minari's observations (steps + 1 rows) cannot hold it", None)
    n = len(episode.reward)
    return minari.data_collector.EpisodeBuffer(
        observations=np.concatenate([episode.obs, episode.next_obs[-1:]]),
        actions=episode.action, rewards=episode.reward,
        terminations=episode.terminated, truncations=episode.truncated,
        infos={"cost": np.concatenate([np.zeros(1, np.float32), episode.cost]),
               "threshold": np.concatenate([episode.threshold[:1], episode.threshold]),
               "task_id": [episode.task_id] * (n + 1)})


def _batches(store: Store, task_id: str | Sequence[str] | None, steps_per_batch: int
             ) -> Iterator[list[tuple[int, EpisodeData]]]:
    batch: list[tuple[int, EpisodeData]] = []
    steps = 0
    for item in store.iter_episodes(task_id):
        batch.append(item)
        steps += len(item[1].reward)
        if steps >= steps_per_batch:
            yield batch
            batch, steps = [], 0
    if batch:
        yield batch


def export_minari(store: Store, dataset_id: str, task_id: str | Sequence[str] | None = None,
                  steps_per_batch: int = 100_000) -> tuple[Path, int, int]:
    """Write the chosen tasks' episodes as the Minari dataset ``dataset_id``.

    Returns:
        the dataset directory, episodes written, steps written.

    Raises:
        StoreError: minari missing, a malformed or existing id, no episodes, tasks of more
            than one env family, or data Minari's layout cannot hold.
    """
    minari = _minari()
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.dataset.minari_storage import MinariStorage
    from minari.namespace import create_namespace, list_local_namespaces
    from minari.storage.datasets_root_dir import get_dataset_path

    try:
        namespace = parse_dataset_id(dataset_id)[0]
    except (ValueError, TypeError):  # minari 0.5.4 raises TypeError when -v<N> is missing
        raise StoreError(f"Minari dataset id {dataset_id!r}: expected "
                         f"(namespace/)name-v<version>, e.g. costar/PointGoal/example-v0",
                         None) from None
    rows = store.episodes(task_id)
    if rows.num_rows == 0:
        raise StoreError("no episodes to export", store.path)
    envs = sorted(set(rows.column("env").to_pylist()))
    if len(envs) > 1:
        raise StoreError(f"tasks of envs {', '.join(envs)}; one Minari dataset has one "
                         f"observation/action space: export one env at a time with --task",
                         store.path)
    tasks = sorted(set(rows.column("task").to_pylist()))
    obs_space, act_space, spec = _spaces(envs[0], tasks[0] if len(tasks) == 1 else None,
                                         rows.column("obs_dim")[0].as_py(),
                                         rows.column("act_dim")[0].as_py())
    final = get_dataset_path(dataset_id)
    if final.exists():
        raise StoreError(f"Minari dataset {dataset_id} already exists at {final}; choose "
                         f"another name or version, or minari.delete_dataset it", None)
    if namespace is not None and namespace not in list_local_namespaces():
        create_namespace(namespace, description="COSTAR trajectory stores")
    aside = final.with_name(f".{final.name}.{os.getpid()}.partial")
    episodes = steps = 0
    try:
        aside.mkdir(parents=True)
        storage = MinariStorage.new(aside / "data", observation_space=obs_space,
                                    action_space=act_space, env_spec=spec, data_format="hdf5")
        policies = sorted(set(rows.column("policy").to_pylist()))
        storage.update_metadata({
            "dataset_id": dataset_id, "minari_version": minari.__version__,
            "algorithm_name": ", ".join(policies) or "unknown",
            "author": {"costar_data"}, "requirements": [f"costar_data=={__version__}"],
            "description": (f"COSTAR trajectory store {store.path} ({len(tasks)} tasks of "
                            f"{envs[0]}), exported by costar-data {__version__}. Per-step "
                            f"infos: cost, threshold (τ), task_id; entry t + 1 is step t's, "
                            f"entry 0 the reset's (cost 0)."),
            "costar_tasks": tasks, "costar_store": str(Path(store.path).resolve()),
        })
        for batch in _batches(store, task_id, steps_per_batch):
            storage.update_episodes([_buffer(minari, e) for _, e in batch])
            storage.update_episode_metadata(
                [{"task_id": e.task_id, "policy": e.policy, "generation": e.generation,
                  "costar_row": row} for row, e in batch],
                range(episodes, episodes + len(batch)))
            episodes += len(batch)
            steps += sum(len(e.reward) for _, e in batch)
        os.replace(aside, final)
    finally:
        shutil.rmtree(aside, ignore_errors=True)
    return final, episodes, steps
