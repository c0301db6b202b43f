"""Re-running a recipe never duplicates its episodes; --add collects new ones (issue 12,
points 3, 13 and 14)."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np

from costar_data.collect.cli import main
from costar_data.store import Store

REPO = Path(__file__).resolve().parents[2]
TASKS = "PointGoal:A:tau=20,PointGoal:B:tau=25"


def _fingerprint(store: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((store / "segments").iterdir()) if p.is_file()}


def _collect(capsys, store: Path, *flags: str) -> tuple[int, str, str]:
    code = main(["--tasks", TASKS, "--store", str(store), "--quiet", *flags])
    out, err = capsys.readouterr()
    return code, out, err


def _firsts(store: Path) -> dict[str, list[bytes]]:
    """Each task's episodes, as the bytes of their first observation, sorted."""
    s = Store(store)
    data = s.load(fields=["obs", "reward"])
    task = s.episodes().column("task").to_pylist()
    out: dict[str, list[bytes]] = {}
    for i in np.flatnonzero(data["t"] == 0):
        out.setdefault(task[int(data["episode"][i])], []).append(data["obs"][i].tobytes())
    return {k: sorted(v) for k, v in out.items()}


def test_rerun_is_a_no_op_more_episodes_fill_up_and_add_collects_new(tmp_path, capsys):
    store = tmp_path / "s"
    assert _collect(capsys, store, "--episodes", "1")[0] == 0
    before = _fingerprint(store)

    code, out, err = _collect(capsys, store, "--episodes", "1")
    assert code == 0 and err == ""
    assert "already holds all 2 episodes of this recipe" in out and "nothing collected" in out
    assert _fingerprint(store) == before  # nothing written, nothing rewritten

    # asking for 2 per task collects only the one missing per task: the same data a fresh
    # 2-episode collection has
    code, out, _ = _collect(capsys, store, "--episodes", "2")
    assert code == 0 and "holds 2 of this recipe's 4 episodes; collecting the 2 missing" in out
    assert Store(store).episodes().num_rows == 4
    fresh = tmp_path / "fresh"
    assert _collect(capsys, fresh, "--episodes", "2")[0] == 0
    assert _firsts(store) == _firsts(fresh)

    # --add: one more per task, with new seeds (no first observation repeats)
    code, out, _ = _collect(capsys, store, "--episodes", "1", "--add")
    assert code == 0 and "--add collects 2 more" in out
    firsts = _firsts(store)
    assert [len(v) for v in firsts.values()] == [3, 3]
    assert all(len(set(v)) == 3 for v in firsts.values())


def test_rerunning_the_example_recipe_leaves_the_committed_store_alone(tmp_path, capsys):
    copy = tmp_path / "example"
    shutil.copytree(REPO / "datasets" / "example", copy)
    before = _fingerprint(copy)
    code = main([str(REPO / "datasets" / "example.toml"), "--store", str(copy), "--quiet"])
    out = capsys.readouterr().out
    assert code == 0 and "already holds all 32 episodes of this recipe" in out
    assert _fingerprint(copy) == before


def test_a_switch_after_the_episode_end_is_refused(tmp_path, capsys):
    code = main(["--tasks", "PointGoal:A>B@1500:tau=24", "--store", str(tmp_path / "s"),
                 "--quiet"])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == 1 and line.startswith("costar-collect: error: ")
    assert "'PointGoal:A>B@1500:tau=24'" in line and "switches at step 1500" in line
    assert "1000-step episode" in line
    assert not (tmp_path / "s").exists()


def test_the_bar_names_env_and_suite(tmp_path, capsys):
    code = main(["--env", "CarGoal", "--tasks", "CarGoal:A:tau=20", "--episodes", "1",
                 "--store", str(tmp_path / "car")])
    err = capsys.readouterr().err
    assert code == 0 and f"collect CarGoal (1 task) → {tmp_path / 'car'}" in err
    assert "collect default" not in err


def test_an_unreachable_ray_head_fails_before_any_bar(tmp_path, capsys, monkeypatch):
    # Ray reads its loopback switch once, at import: this may be the suite's first import of
    # ray, and the scale tests' loopback cluster needs the switch off from the start.
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    code = main(["--tasks", TASKS, "--episodes", "1", "--store", str(tmp_path / "s"),
                 "--backend", "ray", "--address", "127.0.0.1:1"])
    err = capsys.readouterr().err
    (line,) = err.splitlines()
    assert code == 1 and line.startswith("costar-collect: error: backend 'ray'")
    assert "%|" not in err and "collect PointGoal" not in err
