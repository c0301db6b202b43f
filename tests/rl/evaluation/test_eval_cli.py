"""costar-eval evaluates a run on its own training tasks by default; other draws only by flags;
a bad --suite is answered with the suite names (issue 12, point 10)."""

from __future__ import annotations

import json

import pytest
from tiny_runs import TINY_EPOCH, tiny_loop

from costar_data.rl.evaluation.cli import main
from costar_data.rl.loop import train
from costar_data.tasks import suite

EVAL = ["--episodes", "1", "--envs", "1", "--max-episode-steps", "20"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two tiny mcrpo runs of the train suite: seed 0 and seed 3 (different τ draws)."""
    root = tmp_path_factory.mktemp("eval-cli")
    out = {}
    for seed in (0, 3):
        cfg = tiny_loop(root, f"seed{seed}", seed=seed, steps=TINY_EPOCH, max_episode_steps=50)
        out[seed] = train(cfg).out
    return out


def _tasks(out_dir) -> list[str]:
    rows = json.loads((out_dir / "eval.json").read_text())["pooled"]
    return sorted({r["task"] for r in rows})


def test_default_is_the_runs_own_training_tasks(runs, tmp_path, capsys):
    code = main(["--run", str(runs[3]), "--out", str(tmp_path / "e"), *EVAL])
    out = capsys.readouterr().out
    assert code == 0
    assert "suite train (seed 3, the runs' own training tasks)" in out
    assert _tasks(tmp_path / "e") == sorted(t.id for t in suite("train", "PointGoal", seed=3))


def test_other_draws_by_explicit_flags(runs, tmp_path, capsys):
    code = main(["--run", str(runs[0]), "--suite", "train", "--suite-seed", "12345",
                 "--out", str(tmp_path / "e"), *EVAL])
    assert code == 0 and "suite train (seed 12345)" in capsys.readouterr().out
    assert _tasks(tmp_path / "e") == sorted(t.id for t in suite("train", "PointGoal",
                                                                seed=12345))


def test_runs_of_different_tasks_need_an_explicit_suite(runs, tmp_path, capsys):
    code = main(["--run", str(runs[0]), str(runs[3]), "--out", str(tmp_path / "e"), *EVAL])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == 1 and "the runs trained on different tasks" in line and "--suite" in line
    assert not (tmp_path / "e").exists()


def test_a_bad_suite_lists_the_suite_names(runs, tmp_path, capsys):
    code = main(["--run", str(runs[0]), "--suite", "ood-thresh", "--out", str(tmp_path / "e"),
                 *EVAL])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == 1 and line.startswith("costar-eval: error: suite 'ood-thresh': expected one "
                                         "of train, ood-cost, ood-threshold, multi")
    assert "Env:schedule" not in line and not (tmp_path / "e").exists()
