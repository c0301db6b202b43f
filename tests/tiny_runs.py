"""Tiny but real training runs that many tests share: one update per epoch on a 16-unit
network, PointGoal's train suite with 2 envs and 100-step episodes, so a run takes seconds."""

from pathlib import Path

from costar_data.rl.config import RLConfig
from costar_data.rl.loop import LoopConfig

TINY_EPOCH = 400  # env steps per epoch: 2 envs × 200 steps = 2 episodes of 100 per env


def tiny_rl(**overrides) -> RLConfig:
    """The RLConfig of a tiny run; ``overrides`` replace any field."""
    return RLConfig(**({"steps_per_epoch": TINY_EPOCH, "update_iters": 1, "batch_size": 200,
                        "hidden_sizes": (16,), "cup_update_iters": 1, "cup_batch_size": 200}
                       | overrides))


def tiny_loop(root: Path, name: str = "run", **overrides) -> LoopConfig:
    """A two-epoch MCRPO run, its store at ``root/store`` and its run at ``root/name``;
    ``overrides`` replace any field."""
    base = {"store": str(root / "store"), "out": str(root / name), "algo": "mcrpo",
            "env": "PointGoal", "suite": "train", "steps": 2 * TINY_EPOCH, "envs": 2,
            "progress": False, "max_episode_steps": 100, "rl": tiny_rl()}
    return LoopConfig(**(base | overrides))
