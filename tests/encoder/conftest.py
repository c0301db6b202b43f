"""Fixtures of the encoder tests: synthetic arrays shaped like ``Store.load`` output, and small
real stores written by the real collector (real MuJoCo episodes), shared by the whole session."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from costar_data.collect.collector import collect_all
from costar_data.collect.recipe import Recipe
from costar_data.encoder import EncoderConfig
from costar_data.tasks import TaskSpec, suite

OBS_DIM, ACT_DIM = 6, 2


def _synthetic_arrays(
    tasks: list[TaskSpec], episodes: int = 3, steps: int = 200, seed: int = 0
) -> list[dict[str, np.ndarray]]:
    """Random transitions (obs 6, action 2) whose cost rate depends on the task.

    Episode ids are distinct across tasks, as rows of ``Store.episodes()`` are.

    ``obs[:, 0]`` holds a unique row code (task · 1e6 + episode · 1e3 + t) so tests can check
    which rows a window gathered.
    """
    rng = np.random.default_rng(seed)
    out = []
    for index, task in enumerate(tasks):
        n = episodes * steps
        episode = np.repeat(np.arange(episodes) + 10 * index, steps).astype(np.int64)
        t = np.tile(np.arange(steps), episodes).astype(np.int32)
        obs = rng.normal(size=(n, OBS_DIM)).astype(np.float32)
        obs[:, 0] = index * 1e6 + episode * 1e3 + t
        out.append({
            "obs": obs,
            "action": rng.uniform(-1, 1, size=(n, ACT_DIM)).astype(np.float32),
            "reward": rng.normal(size=n).astype(np.float32),
            "next_obs": np.roll(obs, -1, axis=0),
            "cost": (rng.random(n) < 0.05 * (index + 1)).astype(np.float32),
            "threshold": np.full(n, task.threshold, np.float32),
            "terminated": np.zeros(n, bool),
            "truncated": (t == steps - 1),
            "episode": episode,
            "t": t,
        })
    return out


@pytest.fixture
def make_arrays() -> Callable[..., list[dict[str, np.ndarray]]]:
    """Factory ``make_arrays(tasks, episodes=3, steps=200, seed=0)``."""
    return _synthetic_arrays


@pytest.fixture
def train_tasks() -> list[TaskSpec]:
    return suite("train", "PointGoal", seed=0, n_tasks=4)


@pytest.fixture
def arrays(train_tasks: list[TaskSpec]) -> list[dict[str, np.ndarray]]:
    return _synthetic_arrays(train_tasks)


@pytest.fixture(scope="session")
def small_config() -> EncoderConfig:
    """The default architecture, shrunk to train in seconds on two busy CPU cores."""
    return EncoderConfig(window=16, width=32, heads=2, layers=1, ff_width=64, residual_hidden=32,
                         z_dim=8)


def _collect(root: Path, **recipe: object) -> Path:
    collect_all(Recipe(env="PointGoal", workers=1, store=str(root), **recipe), progress=False)
    return root


@pytest.fixture(scope="session")
def train_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 train-suite tasks (τ differs, schedule A>B@500) × 3 episodes of the goal-seeker."""
    return _collect(tmp_path_factory.mktemp("train-store"), suite="train", n_tasks=4, episodes=3)


@pytest.fixture(scope="session")
def multi_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 8 multi-suite tasks (4 schedules × τ 20, 25) × 2 episodes."""
    return _collect(tmp_path_factory.mktemp("multi-store"), suite="multi", episodes=2)


@pytest.fixture(scope="session")
def heldout_multi_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``multi_store``'s recipe with seed 1: other episodes of the same tasks, never trained on."""
    return _collect(tmp_path_factory.mktemp("heldout-multi-store"), suite="multi", episodes=2,
                    seed=1)


@pytest.fixture(scope="session")
def one_task_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _collect(tmp_path_factory.mktemp("one-task-store"), tasks=("PointGoal:A:tau=20",),
                    episodes=2)
