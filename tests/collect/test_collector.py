"""The collector end to end: real MuJoCo episodes written to real MCAP segments and read back."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from costar_data.collect import Recipe, collect_all
from costar_data.collect.policies import make_policy
from costar_data.collect.worker import episode_seed, jobs_for
from costar_data.store import Store

TASKS = ("PointGoal:A>B@500:tau=20", "PointGoal:B:tau=25")


def _recipe(store: Path, **kw: object) -> Recipe:
    base = {"env": "PointGoal", "tasks": TASKS, "episodes": 1, "store": str(store), "seed": 7}
    base.update(kw)
    return Recipe(**base)


def test_collect_writes_every_episode_of_every_task(tmp_path: Path) -> None:
    result = collect_all(_recipe(tmp_path / "s"), progress=False)
    assert (result.episodes, result.steps) == (2, 2000)
    store = Store(tmp_path / "s")
    assert sorted(t.id for t in store.tasks()) == sorted(TASKS)
    episodes = store.episodes()
    assert episodes.num_rows == 2 and set(episodes.column("steps").to_pylist()) == {1000}
    data = store.load(TASKS[0])
    assert data["obs"].shape[0] == 1000 and np.all(data["threshold"] == 20.0)
    np.testing.assert_array_equal(data["obs"][1:], data["next_obs"][:-1])
    assert "collected 2 episodes (2000 steps) of 2 tasks" in result.summary()


def test_goal_seeker_reaches_goals_and_crosses_hazards(tmp_path: Path) -> None:
    collect_all(_recipe(tmp_path / "s", tasks=("PointGoal:A:tau=20",), episodes=2),
                progress=False)
    data = Store(tmp_path / "s").load()
    assert data["reward"].max() > 0.9   # the +1 goal bonus was earned
    assert data["cost"].sum() > 0       # and hazards were crossed


def test_worker_count_does_not_change_the_data(tmp_path: Path) -> None:
    collect_all(_recipe(tmp_path / "one", episodes=2), progress=False)
    collect_all(_recipe(tmp_path / "two", episodes=2, workers=2), progress=False)
    one, two = Store(tmp_path / "one"), Store(tmp_path / "two")
    # at most one segment per worker; so short a run may end in the parent before the spawned
    # worker has started and pulled a job
    assert 1 <= len(list((tmp_path / "two" / "segments").glob("*.mcap"))) <= 2
    for task in TASKS:
        a, b = one.episodes(task), two.episodes(task)
        assert sorted(a.column("return").to_pylist()) == sorted(b.column("return").to_pylist())


def test_jobs_interleave_tasks_and_seeds_are_distinct() -> None:
    recipe = Recipe(env="PointGoal", tasks=TASKS, episodes=3)
    jobs = jobs_for(recipe)
    assert jobs[:2] == [(0, 0), (1, 0)] and len(jobs) == 6
    assert len({episode_seed(0, t, e) for t, e in jobs}) == 6


def test_missing_policy_checkpoint_is_a_clear_error() -> None:
    import gymnasium

    env = gymnasium.make("costar/PointGoal-v0")
    with pytest.raises(ValueError, match=r"policy 'checkpoint:/nonexistent\.pt': "):
        make_policy("checkpoint:/nonexistent.pt", env, "PointGoal")


def _cli(*args: str, **kw: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "costar_data.collect.cli", *args],
                          capture_output=True, text=True, timeout=300, **kw)


def test_cli_bad_recipe_is_one_line_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('env = "PointGoal"\nepisodes = -1\n')
    run = _cli(str(bad), "--quiet")
    assert run.returncode == 1
    assert run.stderr.strip().count("\n") == 0 and "Traceback" not in run.stderr
    assert "bad.toml" in run.stderr and "episodes" in run.stderr


def test_cli_help_explains_every_flag() -> None:
    run = _cli("--help")
    assert run.returncode == 0
    for flag in ("--env", "--suite", "--tasks", "--episodes", "--policy", "--store",
                 "--workers", "--seed"):
        assert flag in run.stdout


@pytest.mark.expensive
def test_sigkilled_collector_loses_at_most_its_unfinished_episode(tmp_path: Path) -> None:
    store_dir = tmp_path / "s"
    process = subprocess.Popen(
        [sys.executable, "-m", "costar_data.collect.cli", "--env", "PointGoal", "--episodes",
         "50", "--store", str(store_dir), "--quiet", "--workers", "2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until both workers have flushed a few episodes
        segments = store_dir / "segments"
        partials = list(segments.glob("*.mcap.partial")) if segments.exists() else []
        if len(partials) == 2 and min(p.stat().st_size for p in partials) > 3_000_000:
            break
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    from costar_data.store.recovery import partial_in_use, recover_store

    deadline = time.time() + 30  # the killed workers' locks go when the kernel reaps them
    while any(partial_in_use(p) for p in partials) and time.time() < deadline:
        time.sleep(0.1)

    results = recover_store(store_dir / "segments")
    kept, lost = sum(r.kept for r in results), sum(r.lost for r in results)
    assert len(results) == 2 and kept >= 2
    assert all(r.lost <= 1 for r in results)  # at most the unfinished episode per worker
    assert lost <= 2
    store = Store(store_dir)
    assert store.episodes().num_rows == kept
    data = store.load()
    assert data["obs"].shape[0] == sum(store.episodes().column("steps").to_pylist())
