"""TensorBoard event files, read back with TensorBoard's own reader (``event_accumulator``)."""

from __future__ import annotations

import csv
import math
import shutil

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from costar_data.rl.cli import main as finetune_main
from costar_data.rl.run.log import CSV_NAME, TB_DIR
from costar_data.rl.run.tb_events import ScalarWriter


def _read(log_dir) -> dict[str, list[tuple[int, float]]]:
    """Every scalar series TensorBoard shows for ``log_dir``: tag → [(step, value)]."""
    acc = EventAccumulator(str(log_dir))  # purges orphaned data, as TensorBoard does
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_scalars_round_trip(tmp_path):
    writer = ScalarWriter(tmp_path)
    writer.add_scalars(100, {"charts/ep_cost": 12.5, "losses/value": -0.25})
    writer.add_scalars(200, {"charts/ep_cost": 7.0})
    assert _read(tmp_path) == {"charts/ep_cost": [(100, 12.5), (200, 7.0)],
                               "losses/value": [(100, -0.25)]}  # on disk before close()
    writer.close()


def test_a_resumed_writer_supersedes_later_steps(tmp_path):
    first = ScalarWriter(tmp_path)
    for step in (100, 200, 300):  # the run was killed after logging 300, checkpointed at 200
        first.add_scalars(step, {"charts/x": step})
    first.close()
    second = ScalarWriter(tmp_path, purge_step=201)
    second.add_scalars(300, {"charts/x": -1.0})
    second.close()
    assert first.path != second.path and len(list(tmp_path.iterdir())) == 2
    assert _read(tmp_path) == {"charts/x": [(100, 100.0), (200, 200.0), (300, -1.0)]}


def _finetune(store, out, steps: int, resume: bool) -> None:
    argv = ["--algo", "mcrpo", "--env", "PointGoal", "--store", str(store), "--out", str(out),
            "--steps", str(steps), "--steps-per-epoch", "200", "--envs", "2",
            "--max-episode-steps", "20", "--update-iters", "1", "--hidden-sizes", "16",
            "--eval-every", "1", "--eval-tasks", "1", "--no-progress"]
    assert finetune_main(argv + ["--resume"] * resume) == 0


def _csv_scalars(out) -> dict[str, list[tuple[int, float]]]:
    with (out / CSV_NAME).open(newline="") as f:
        rows = list(csv.DictReader(f))
    series: dict[str, list[tuple[int, float]]] = {}
    for row in rows:
        for key, value in row.items():
            if "/" in key and value not in ("", None) and math.isfinite(float(value)):
                series.setdefault(key, []).append((int(row["env_steps"]), float(value)))
    return series


@pytest.mark.expensive
def test_finetune_resume_shows_every_scalar_once(tmp_path):
    store, out = tmp_path / "store", tmp_path / "run"
    _finetune(store, out, 400, resume=False)  # epochs 1-2
    shutil.copy(out / "checkpoint.pt", tmp_path / "epoch2.pt")
    _finetune(store, out, 600, resume=True)  # epoch 3
    # killed after epoch 3's log but before its checkpoint: the resume redoes epoch 3
    shutil.copy(tmp_path / "epoch2.pt", out / "checkpoint.pt")
    _finetune(store, out, 600, resume=True)
    shown = _read(out / TB_DIR)
    assert len(list((out / TB_DIR).iterdir())) == 3
    assert "charts/ep_cost" in shown and "charts/steps_per_s" in shown
    for tag, points in shown.items():
        assert [step for step, _ in points] == [200, 400, 600], tag
    # the same values as progress.csv (cut back and rewritten the same way), as float32
    expected = _csv_scalars(out)
    assert set(shown) == set(expected)
    for tag, points in expected.items():
        assert [v for _, v in shown[tag]] == pytest.approx([v for _, v in points], rel=1e-6)
