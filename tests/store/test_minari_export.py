"""``costar-data export --format minari``: read back with the real ``minari`` package."""

from __future__ import annotations

import sys

import gymnasium
import numpy as np
import pytest

from costar_data.store import Store
from costar_data.store.cli import main as cli_main
from costar_data.tasks import TaskSpec, suite

minari = pytest.importorskip("minari")  # the [minari] extra, also in [test]

DATASET = "costar/PointGoal/test-v0"


@pytest.fixture
def root(tmp_path, monkeypatch):
    """Minari's datasets root, as its users point it: $MINARI_DATASETS_PATH."""
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


@pytest.fixture
def store(tmp_path, episode):
    """Two episodes of each of three PointGoal tasks, with the env's real dims (44, 2)."""
    tasks = suite("train", "PointGoal", seed=0, n_tasks=3)
    store = Store(tmp_path / "store", create=True)
    rng = np.random.default_rng(0)
    with store.writer(tasks, policy="random", seed=0) as w:
        for steps in (30, 45):
            for task in tasks:
                w.write_episode(episode(task, rng, steps=steps, obs_dim=44, act_dim=2))
    return store


def _export(*args: str) -> int:
    return cli_main(["export", *args, "--format", "minari"])


def test_minari_reads_back_what_the_store_holds(store, root, capsys):
    assert _export(str(store.path), DATASET) == 0
    assert "wrote 6 episodes (225 transitions)" in capsys.readouterr().out
    dataset = minari.load_dataset(DATASET)
    assert dataset.total_episodes == 6 and dataset.total_steps == 225
    env = gymnasium.make("costar/PointGoal-v0")
    assert dataset.observation_space == env.observation_space
    assert dataset.action_space == env.action_space
    assert dataset.spec.env_spec.id == "costar/PointGoal-v0"
    meta = dataset.storage.metadata
    assert meta["algorithm_name"] == "random" and meta["dataset_id"] == DATASET
    assert meta["costar_tasks"] == sorted(t.id for t in store.tasks())
    episodes = list(dataset.iterate_episodes())
    stored = list(store.iter_episodes())
    assert len(episodes) == len(stored)
    for ep, (_, want) in zip(episodes, stored, strict=True):
        np.testing.assert_array_equal(ep.observations[:-1], want.obs)
        np.testing.assert_array_equal(ep.observations[1:], want.next_obs)
        np.testing.assert_array_equal(ep.actions, want.action)
        np.testing.assert_array_equal(ep.rewards, want.reward)
        np.testing.assert_array_equal(ep.terminations, want.terminated)
        np.testing.assert_array_equal(ep.truncations, want.truncated)
        np.testing.assert_array_equal(ep.infos["cost"][1:], want.cost)  # [0]: the reset
        np.testing.assert_array_equal(ep.infos["threshold"][1:], want.threshold)
        assert {t.decode() for t in ep.infos["task_id"]} == {want.task_id}
        assert len(ep.infos["cost"]) == len(ep.rewards) + 1
    first = next(iter(dataset.storage.get_episode_metadata([0])))
    assert first["task_id"] == stored[0][1].task_id and first["costar_row"] == stored[0][0]
    assert first["policy"] == "random"


def test_one_task_keeps_its_task_for_recover_environment(store, root):
    task = store.tasks()[1].id
    assert _export(str(store.path), DATASET, "--task", task) == 0
    dataset = minari.load_dataset(DATASET)
    assert dataset.total_episodes == 2
    assert dataset.recover_environment().unwrapped.task.id == task


def test_refusals_leave_nothing_behind(store, root, tmp_path, capsys, episode):
    assert _export(str(store.path), DATASET) == 0
    capsys.readouterr()
    assert _export(str(store.path), DATASET) == 1  # Minari never overwrites a dataset
    assert "already exists" in capsys.readouterr().err
    assert _export(str(store.path), "no-version") == 1
    assert "expected (namespace/)name-v<version>" in capsys.readouterr().err
    swimmer = TaskSpec("SwimmerVelocity", "half@500", 25.0)
    with store.writer([swimmer], policy="random", seed=1) as w:
        w.write_episode(episode(swimmer, np.random.default_rng(1), steps=20))
    assert _export(str(store.path), "costar/mixed-v0") == 1
    assert "one env at a time with --task" in capsys.readouterr().err
    leftovers = [p.name for p in root.rglob("*") if p.name.startswith(".")]
    assert leftovers == [] and sorted(minari.list_local_datasets()) == [DATASET]


def test_without_minari_one_line_says_what_to_install(store, root, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari fails
    assert _export(str(store.path), DATASET) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install "costar_data[minari]"' in err[0]
    assert not root.exists() or not any(root.iterdir())
