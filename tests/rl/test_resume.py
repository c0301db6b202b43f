"""``--resume`` after SIGKILL neither loses nor duplicates stored episodes."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from costar_data.rl.config import RLConfig
from costar_data.rl.loop import LoopConfig, train
from costar_data.rl.run.checkpoint import (
    PENDING_NAME,
    RunCheckpointError,
    discard_unfinished,
    load_checkpoint,
    mark_pending,
)
from costar_data.store import EpisodeData, Store

EPOCH = 2000  # 2 envs × 1000 steps, 50-step episodes: 40 episodes per epoch
EPOCHS = 3

_CHILD = """
import sys
from costar_data.rl.config import RLConfig
from costar_data.rl.loop import LoopConfig, train
store, out = sys.argv[1], sys.argv[2]
train(LoopConfig(store=store, out=out, algo="mcrpo", env="PointGoal", steps={steps}, envs=2,
                 progress=False, max_episode_steps=50,
                 rl=RLConfig(steps_per_epoch={epoch}, update_iters=1, hidden_sizes=(16,))))
"""


def _config(store: Path, out: Path, resume: bool) -> LoopConfig:
    return LoopConfig(store=str(store), out=str(out), algo="mcrpo", env="PointGoal",
                      steps=EPOCHS * EPOCH, envs=2, progress=False, max_episode_steps=50,
                      resume=resume,
                      rl=RLConfig(steps_per_epoch=EPOCH, update_iters=1, hidden_sizes=(16,)))


def _wait_for_second_epoch_episodes(out: Path, proc: subprocess.Popen, timeout: float) -> None:
    """Until epoch 1 is checkpointed and epoch 2's .partial has grown by some episodes."""
    deadline = time.monotonic() + timeout
    first_size = None
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the run ended before it could be killed"
        pending = out / PENDING_NAME
        if (out / "checkpoint.pt").exists() and pending.exists():
            partial = Path(json.loads(pending.read_text())["segments"][0]["partial"])
            if load_checkpoint(out / "checkpoint.pt")["epoch"] == 1 and partial.exists():
                size = partial.stat().st_size
                first_size = first_size or size
                if size > first_size + 20_000:
                    return
        time.sleep(0.02)
    raise AssertionError("the run never reached the middle of epoch 2")


@pytest.mark.expensive
def test_resume_after_sigkill_loses_and_duplicates_nothing(tmp_path):
    store_dir, out = tmp_path / "store", tmp_path / "run"
    code = _CHILD.format(steps=EPOCHS * EPOCH, epoch=EPOCH)
    proc = subprocess.Popen([sys.executable, "-c", code, str(store_dir), str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for_second_epoch_episodes(out, proc, timeout=240)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    before = Store(store_dir).episodes()
    kept = load_checkpoint(out / "checkpoint.pt")["segments"]
    assert len(kept) == 1 and before.num_rows == 40  # the .partial is invisible to readers
    assert list((store_dir / "segments").glob("*.partial"))  # the killed epoch's episodes

    result = train(_config(store_dir, out, resume=True))

    after = Store(store_dir).episodes()
    assert not list((store_dir / "segments").glob("*.partial"))
    assert result.segments[:1] == kept and len(result.segments) == EPOCHS
    assert sorted(set(after.column("segment").to_pylist())) == sorted(result.segments)
    assert after.num_rows == EPOCHS * 40  # nothing lost, nothing twice
    first = after.filter(np.array(after.column("segment").to_pylist()) == kept[0])
    assert first.column("return").to_pylist() == before.column("return").to_pylist()
    assert sorted(after.column("generation").to_pylist()) == sorted([1, 2, 3] * 40)
    with (out / "progress.csv").open() as f:
        assert [int(r["epoch"]) for r in csv.DictReader(f)] == [1, 2, 3]


def test_a_run_moved_with_its_store_resumes_there_and_another_store_is_refused(tmp_path):
    first = train(dataclasses.replace(_config(tmp_path / "store", tmp_path / "run", False),
                                      steps=EPOCH))
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("store", "run"):
        shutil.move(tmp_path / name, moved / name)
    Store(tmp_path / "other", create=True)  # a store without this run's segments
    with pytest.raises(RunCheckpointError, match=r"saved store=.*resume with the same settings"):
        train(_config(tmp_path / "other", moved / "run", resume=True))

    result = train(_config(moved / "store", moved / "run", resume=True))

    assert result.segments[:1] == first.segments and len(result.segments) == EPOCHS
    assert Store(moved / "store").episodes().num_rows == EPOCHS * 40
    assert not (tmp_path / "store").exists()
    assert not list((tmp_path / "other" / "segments").glob("*"))


def _episode(task_id: str) -> EpisodeData:
    n = 5
    return EpisodeData(task_id=task_id, obs=np.zeros((n, 3)), action=np.zeros((n, 2)),
                       reward=np.ones(n), next_obs=np.zeros((n, 3)), cost=np.zeros(n),
                       threshold=np.full(n, 25.0), terminated=np.zeros(n, bool),
                       truncated=np.zeros(n, bool))


def test_discard_removes_only_the_unfinished_segment(tmp_path):
    store = Store(tmp_path / "store", create=True)
    task = "PointGoal:A:tau=25"
    done = store.writer([task])
    done.write_episode(_episode(task))
    kept = done.close()
    # killed after closing the epoch's segment but before the checkpoint listed it
    late = store.writer([task])
    mark_pending(tmp_path, [(late.path, late.partial_path)])
    late.write_episode(_episode(task))
    late.close()
    assert discard_unfinished(tmp_path, {kept.name}) == [late.path]
    assert kept.exists() and not late.path.exists()
    assert not (tmp_path / PENDING_NAME).exists()
    # a completed segment named by the pending record is kept
    mark_pending(tmp_path, [(kept, kept.with_name(kept.name + ".partial"))])
    assert discard_unfinished(tmp_path, {kept.name}) == []
    assert kept.exists()


def test_discard_after_a_move_looks_in_the_store_it_is_given(tmp_path):
    # killed mid-epoch, then the store was copied elsewhere: only the copy's segment goes
    old = Store(tmp_path / "old", create=True)
    task = "PointGoal:A:tau=25"
    late = old.writer([task])
    mark_pending(tmp_path, [(late.path, late.partial_path)])
    late.write_episode(_episode(task))
    late.close()
    shutil.copytree(tmp_path / "old", tmp_path / "new")
    copy = tmp_path / "new" / "segments" / late.path.name
    assert discard_unfinished(tmp_path, set(), tmp_path / "new") == [copy]
    assert late.path.exists() and not copy.exists()


def test_discard_refuses_a_segment_a_live_writer_holds(tmp_path):
    store = Store(tmp_path / "store", create=True)
    task = "PointGoal:A:tau=25"
    with store.writer([task]) as live:
        mark_pending(tmp_path, [(live.path, live.partial_path)])
        live.write_episode(_episode(task))
        with pytest.raises(RunCheckpointError, match="live run"):
            discard_unfinished(tmp_path, set())
        assert live.partial_path.exists()


def test_a_run_checkpoint_from_before_per_task_constraints_is_refused_in_one_line(tmp_path):
    import torch

    from costar_data.rl.run.checkpoint import RunCheckpointError, load_checkpoint
    path = tmp_path / "checkpoint.pt"
    torch.save({"format": "costar-run/1", "recent": []}, path)
    with pytest.raises(RunCheckpointError, match=r"format 'costar-run/1'.*train again") as info:
        load_checkpoint(path)
    assert "\n" not in str(info.value)


def test_a_costar_run_1_checkpoint_with_per_task_state_is_read_as_costar_run_2(tmp_path):
    # /1 files written between per-task constraints and the format bump hold /2's payload.
    import torch

    from costar_data.rl.run.checkpoint import FORMAT, load_checkpoint
    path = tmp_path / "checkpoint.pt"
    payload = {"format": "costar-run/1", "recent": {"all": [], "by_task": {}},
               "config": {"rl": {"center_cost_adv": True}}, "epoch": 3}
    torch.save(payload, path)
    loaded = load_checkpoint(path)
    assert loaded["format"] == FORMAT and loaded["epoch"] == 3
