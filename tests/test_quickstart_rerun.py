"""The README's quick-start pipeline, run twice in one directory (small settings): the second
run succeeds, reuses every finished step visibly and adds nothing to the store (issue 12,
point 2)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from costar_data.collect.cli import main as collect
from costar_data.encoder.cli import main as pretrain
from costar_data.rl.cli import main as finetune
from costar_data.rl.evaluation.cli import main as evaluate
from costar_data.store.cli import main as data

ENCODER = ["--window", "8", "--width", "16", "--heads", "2", "--layers", "1", "--ff-width", "32",
           "--residual-hidden", "16", "--z-dim", "4", "--groups", "2", "--eval-windows", "4",
           "--prototype-windows", "4", "--eval-every", "2", "--quiet"]
RL = ["--envs", "2", "--no-progress", "--max-episode-steps", "50", "--steps-per-epoch", "400",
      "--update-iters", "1", "--hidden-sizes", "16"]


def _files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "catalog.parquet"}


def _pipeline(capsys) -> list[str]:
    """The quick start's commands in order (README), each one's stdout; all must exit 0."""
    steps = [
        (collect, ["--tasks", "PointGoal:A>B@500:tau=20,PointGoal:A>B@500:tau=28",
                   "--episodes", "3", "--quiet"]),
        (data, ["info", "datasets/default"]),
        (pretrain, ["--store", "datasets/default", "--steps", "2", *ENCODER]),
        (finetune, ["--store", "datasets/default", "--encoder", "runs/encoder/encoder.pt",
                    "--steps", "400", "--out", "runs/costar", *RL]),
        (finetune, ["--algo", "mcrpo", "--store", "datasets/default", "--steps", "400",
                    "--out", "runs/mcrpo", *RL]),
        (evaluate, ["--run", "runs/costar", "runs/mcrpo", "--suite", "ood-threshold",
                    "--episodes", "1", "--envs", "1", "--max-episode-steps", "20"]),
    ]
    outputs = []
    for command, argv in steps:
        code = command(argv)
        out, err = capsys.readouterr()
        assert code == 0, (argv, out, err)
        outputs.append(out)
    return outputs


def test_the_quick_start_runs_twice_without_duplicating_anything(tmp_path, monkeypatch,
                                                                 capsys):
    monkeypatch.chdir(tmp_path)
    _pipeline(capsys)
    store = _files(tmp_path / "datasets")
    encoder = (tmp_path / "runs" / "encoder" / "encoder.pt").read_bytes()
    runs = {name: _files(tmp_path / "runs" / name) for name in ("costar", "mcrpo")}

    collected, _, trained, costar, mcrpo, evaluated = _pipeline(capsys)
    assert "already holds all 6 episodes of this recipe" in collected
    assert "runs/encoder/encoder.pt was trained with these settings; reusing it" in trained
    assert "the store has changed since" in trained  # the finetune runs appended rollouts
    assert "runs/costar already holds this run, finished" in costar
    assert "runs/mcrpo already holds this run, finished" in mcrpo
    assert "table:" in evaluated
    assert _files(tmp_path / "datasets") == store  # no second copy of anything
    assert (tmp_path / "runs" / "encoder" / "encoder.pt").read_bytes() == encoder
    assert {name: _files(tmp_path / "runs" / name) for name in runs} == runs
