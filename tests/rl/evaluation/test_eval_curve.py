"""The evaluation curve: deterministic episodes on fixed test tasks every few epochs."""

from __future__ import annotations

import csv
import math

import numpy as np
import torch
from tiny_runs import TINY_EPOCH as EPOCH
from tiny_runs import tiny_loop

from costar_data.rl.config import RLConfig
from costar_data.rl.evaluation.curve import EVAL_COLUMNS, curve_tasks, evaluate_curve_point
from costar_data.rl.loop import train
from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.vec_env import make_pinned_vector_env
from costar_data.rl.run.checkpoint import load_checkpoint
from costar_data.store import Store


def test_pinned_envs_run_their_own_task_every_episode():
    tasks = curve_tasks("PointGoal", 3)
    assert len({t.threshold for t in tasks}) == 3 and tasks == curve_tasks("PointGoal", 3)
    envs = make_pinned_vector_env(tasks, seed=0, max_episode_steps=5)
    try:
        _, info = envs.reset(seed=0)
        assert list(info["task_id"]) == [t.id for t in tasks]
        for _ in range(5):  # the episode ends and each env restarts on its own task
            _, _, _, _, info = envs.step(envs.action_space.sample())
        assert list(info["task_id"]) == [t.id for t in tasks]
    finally:
        envs.close()


def test_curve_point_is_deterministic_and_leaves_the_normaliser_alone():
    cfg = RLConfig(hidden_sizes=(16,))
    torch.manual_seed(0)
    ac = ActorCritic(8, 1, 2, cfg)
    count = float(ac.norm.count)
    tasks = curve_tasks("SwimmerVelocity", 2)
    first = evaluate_curve_point(ac, None, tasks, episodes=2, seed=3, max_episode_steps=50)
    again = evaluate_curve_point(ac, None, tasks, episodes=2, seed=3, max_episode_steps=50)
    assert first == again and set(first) == set(EVAL_COLUMNS)
    assert float(ac.norm.count) == count


def test_loop_logs_the_curve_every_eval_every_epochs_and_after_the_last(tmp_path):
    cfg = tiny_loop(tmp_path, env="SwimmerVelocity", steps=3 * EPOCH, eval_every=2,
                    eval_tasks=2)
    result = train(cfg)
    with (tmp_path / "run" / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    logged = [[math.isfinite(float(r[c])) for c in EVAL_COLUMNS] for r in rows]
    assert logged == [[False] * 3, [True] * 3, [True] * 3]  # epochs 1, 2 (every 2), 3 (last)
    assert result.timings["eval"] > 0
    # evaluation episodes are neither stored nor folded into the normaliser
    assert Store(tmp_path / "store").episodes().num_rows == 3 * 4
    state = load_checkpoint(result.checkpoint)
    assert float(state["policy"]["norm.count"]) == 3 * EPOCH
    assert np.isfinite(float(rows[-1]["eval/cost"]))
