"""Shared fixtures: small real stores written with the real writer."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from costar_data.store import EpisodeData, Store
from costar_data.tasks import TaskSpec, suite


@pytest.fixture
def tasks() -> list[TaskSpec]:
    return suite("train", "PointGoal", seed=0, n_tasks=4)


@pytest.fixture
def write_store(tmp_path: Path, tasks: list[TaskSpec], episode: Callable[..., EpisodeData]
                ) -> Callable[..., tuple[Store, list[EpisodeData]]]:
    """Build a store at tmp_path/store: ``segments`` writers of ``per_task`` episodes per task."""

    def build(segments: int = 1, per_task: int = 2, steps: int = 50, seed: int = 0,
              **writer_args: object) -> tuple[Store, list[EpisodeData]]:
        store = Store(tmp_path / "store", create=True)
        rng = np.random.default_rng(seed)
        written = []
        for _ in range(segments):
            with store.writer(tasks, policy="random", seed=seed, **writer_args) as w:
                for _ in range(per_task):
                    for task in tasks:
                        written.append(episode(task, rng, steps=steps))
                        w.write_episode(written[-1])
        return store, written

    return build
