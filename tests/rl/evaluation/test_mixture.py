"""Policy snapshots (``costar-finetune --snapshot-every``) and the mixture ``costar-eval --mixture``
evaluates: which snapshots a span selects, that each episode is played by one component with its
own env seeds, and one-line errors for runs without snapshots and bad fractions."""

from __future__ import annotations

import json

import pytest
import torch
from tiny_runs import TINY_EPOCH as EPOCH_STEPS
from tiny_runs import tiny_loop

from costar_data.rl.evaluation.cli import main
from costar_data.rl.evaluation.evaluate import (
    COMPONENT_SEED_STRIDE,
    evaluate_mixture,
    evaluate_task,
)
from costar_data.rl.loop import train
from costar_data.rl.policy import load_policy, load_snapshots
from costar_data.rl.run.checkpoint import SNAPSHOT_DIR, RunCheckpointError
from costar_data.tasks import TaskSpec

TASK = TaskSpec("PointGoal", "A", 20.0)


def _run(root, name: str, snapshot_every: int, steps: int = 3 * EPOCH_STEPS, **overrides):
    return train(tiny_loop(root, name, steps=steps, max_episode_steps=50, eval_every=0,
                           snapshot_every=snapshot_every, **overrides)).out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A 3-epoch mcrpo run with a snapshot after every epoch, and one without snapshots."""
    root = tmp_path_factory.mktemp("mixture")
    return {"snapshots": _run(root, "snap", 1), "none": _run(root, "none", 0, EPOCH_STEPS)}


def test_a_snapshot_per_epoch_the_last_one_the_checkpoints_policy(runs):
    names = sorted(p.name for p in (runs["snapshots"] / SNAPSHOT_DIR).iterdir())
    assert names == ["epoch_0001.pt", "epoch_0002.pt", "epoch_0003.pt"]
    last = load_snapshots(runs["snapshots"], 1.0)[-1].ac.state_dict()
    final = load_policy(runs["snapshots"]).ac.state_dict()
    assert all(torch.equal(last[k], final[k]) for k in final)
    first = load_snapshots(runs["snapshots"], 1.0)[0].ac.state_dict()
    assert not all(torch.equal(first[k], final[k]) for k in final)  # training moved it


def test_the_span_selects_the_snapshots_of_the_runs_last_fraction(runs):
    assert [p.epochs for p in load_snapshots(runs["snapshots"], 1.0)] == [1, 2, 3]
    # 1,200 steps: the last half is after step 600, epochs 2 (800) and 3 (1,200)
    assert [p.epochs for p in load_snapshots(runs["snapshots"], 0.5)] == [2, 3]
    assert [p.epochs for p in load_snapshots(runs["snapshots"], 0.1)] == [3]


def test_each_episode_is_one_components_with_its_own_seeds(runs):
    components = load_snapshots(runs["snapshots"], 1.0)
    mixed = evaluate_mixture(components, TASK, 4, 2, seed=7, max_episode_steps=50)
    alone = [evaluate_task(p, TASK, n, 2, 7 + i * COMPONENT_SEED_STRIDE, max_episode_steps=50)
             for i, (p, n) in enumerate(zip(components, (2, 1, 1), strict=True))]
    assert sorted(mixed.returns) == sorted(r for part in alone for r in part.returns)
    assert sorted(mixed.costs) == sorted(c for part in alone for c in part.costs)
    assert (mixed.run, mixed.method) == ("snap", "mcrpo")


def test_fewer_episodes_than_components_is_refused(runs):
    with pytest.raises(ValueError, match="3 policies; expected at least one episode each"):
        evaluate_mixture(load_snapshots(runs["snapshots"], 1.0), TASK, 2, 2, seed=0)


def test_a_run_without_snapshots_is_one_line(runs, tmp_path, capsys):
    with pytest.raises(RunCheckpointError, match="--snapshot-every"):
        load_snapshots(runs["none"], 0.5)
    code = main(["--run", str(runs["none"]), "--mixture", "0.5", "--out", str(tmp_path / "e"),
                 "--episodes", "2", "--max-episode-steps", "20"])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == 1 and "no policy snapshot in the last 50%" in line
    assert not (tmp_path / "e").exists()


@pytest.mark.parametrize("fraction", ["0", "1.5"])
def test_a_fraction_outside_0_1_is_one_line(runs, tmp_path, capsys, fraction):
    code = main(["--run", str(runs["snapshots"]), "--mixture", fraction,
                 "--out", str(tmp_path / "e")])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == 1 and f"--mixture {float(fraction)}: expected a fraction in (0, 1]" in line


def test_a_damaged_snapshot_is_one_line(runs, tmp_path):
    copy = tmp_path / "run"
    copy.mkdir()
    (copy / "checkpoint.pt").write_bytes((runs["snapshots"] / "checkpoint.pt").read_bytes())
    (copy / SNAPSHOT_DIR).mkdir()
    (copy / SNAPSHOT_DIR / "epoch_0003.pt").write_bytes(b"not a snapshot")
    with pytest.raises(RunCheckpointError, match=r"epoch_0003\.pt: damaged policy snapshot"):
        load_snapshots(copy, 1.0)


def test_the_cli_reports_the_mixture(runs, tmp_path, capsys):
    code = main(["--run", str(runs["snapshots"]), "--suite", TASK.id, "--mixture", "0.5",
                 "--episodes", "2", "--envs", "1", "--max-episode-steps", "20",
                 "--out", str(tmp_path / "e")])
    out = capsys.readouterr().out
    assert code == 0 and "the mixture of its policy snapshots of epochs 2, 3" in out
    saved = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert saved["mixture"] == 0.5
    assert saved["snapshots"] == {str(runs["snapshots"]): [2, 3]}
    assert saved["per_run"][0]["episodes"] == 2
    assert "uniform mixture of its policy snapshots from the last 50%" in (
        tmp_path / "e" / "table.md").read_text()


def test_a_resumed_run_keeps_snapshotting(tmp_path):
    _run(tmp_path, "run", 1, steps=EPOCH_STEPS)
    _run(tmp_path, "run", 1, steps=2 * EPOCH_STEPS, resume=True)
    assert [p.epochs for p in load_snapshots(tmp_path / "run", 1.0)] == [1, 2]
