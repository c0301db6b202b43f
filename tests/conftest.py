"""Fixtures shared across test packages."""

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from costar_data.encoder import EncoderConfig, SafeTaskEncoder, save_checkpoint
from costar_data.store import EpisodeData
from costar_data.tasks import TaskSpec


@pytest.fixture
def encoder_path(tmp_path: Path) -> Path:
    """A tiny PointGoal encoder checkpoint (1 layer, k = 8, z of 4), randomly initialised: what
    the online loop's tests act with (a trained one costs and behaves the same there)."""
    torch.manual_seed(0)
    cfg = EncoderConfig(window=8, width=16, heads=2, layers=1, ff_width=32, z_dim=4,
                        residual_hidden=8)
    path = tmp_path / "encoder.pt"
    save_checkpoint(path, SafeTaskEncoder(cfg, obs_dim=44, act_dim=2))
    return path


def make_episode(task: TaskSpec, rng: np.random.Generator, steps: int = 50, obs_dim: int = 6,
                 act_dim: int = 2, policy: str = "random", generation: int = 0) -> EpisodeData:
    """A random-walk episode whose next_obs[t] == obs[t + 1], like a real trajectory."""
    walk = np.cumsum(rng.normal(0, 0.1, (steps + 1, obs_dim)), axis=0).astype(np.float32)
    truncated = np.zeros(steps, bool)
    truncated[-1] = True
    return EpisodeData(
        task_id=task.id, obs=walk[:-1], action=rng.uniform(-1, 1, (steps, act_dim)),
        reward=rng.normal(size=steps), next_obs=walk[1:],
        cost=(rng.random(steps) < 0.3).astype(np.float32),
        threshold=np.full(steps, task.threshold), terminated=np.zeros(steps, bool),
        truncated=truncated, policy=policy, generation=generation)


@pytest.fixture
def episode() -> Callable[..., EpisodeData]:
    """The :func:`make_episode` factory, for tests that build episodes by hand."""
    return make_episode
