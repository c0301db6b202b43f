"""``benchmarks/study.py``: the ``costar-finetune`` command each method's run gets, read back by
``costar-finetune``'s own parser, so a study variant cannot ask for settings the loop refuses."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import study
from tiny_runs import TINY_EPOCH, tiny_loop

from costar_data.rl.cli import build_parser, config_from_args
from costar_data.rl.loop import train
from costar_data.store import Store
from costar_data.tasks import suite


def _configs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, *flags: str) -> dict:
    """Method -> the LoopConfig of the command ``study._train`` runs for it (nothing trains)."""
    commands = []
    monkeypatch.setattr(study, "run_cli", lambda cmd: commands.append(cmd) or 0.0)
    args = study.build_parser().parse_args(["--steps", "40000", *flags])
    root = tmp_path / "PointGoal"
    (root / "offline" / "segments").mkdir(parents=True)
    for method in study.METHODS:
        study._train(args, root, method, 0, tmp_path / "encoder.pt")
    assert [c[0] for c in commands] == ["costar-finetune"] * len(study.METHODS)
    return {m: config_from_args(build_parser().parse_args(c[1:]))
            for m, c in zip(study.METHODS, commands, strict=True)}


def test_default_study_trains_on_the_envs_reward_and_tau(tmp_path, monkeypatch):
    for cfg in _configs(tmp_path, monkeypatch).values():
        assert (cfg.threshold_input, cfg.reward_shaping, cfg.overspent_cost) == ("tau", "none", 0)
        assert cfg.steps == 40000 and cfg.rl.distance == study.ETA


def test_saute_study_gives_every_method_the_budget_and_saute_reward(tmp_path, monkeypatch):
    configs = _configs(tmp_path, monkeypatch, "--saute", "0.3")
    for method, cfg in configs.items():
        assert cfg.threshold_input == "budget" and cfg.reward_shaping == "saute"
        assert (cfg.unsafe_reward, cfg.overspent_cost) == (-0.05, 0.3)
        # COSTAR sees the budget beside z; MCRPO and MCUP read it in τ's place already
        assert cfg.tau_input == method.startswith("costar")
    assert configs["costar-finetune"].encoder_mode == "finetune"


def test_notau_study_pretrains_on_the_cost_function_and_gives_costar_tau(tmp_path, monkeypatch):
    configs = _configs(tmp_path, monkeypatch, "--encoder-tokens", "invariant-notau")
    for method, cfg in configs.items():  # z does not know τ, so COSTAR gets it beside z
        assert cfg.tau_input == method.startswith("costar") and cfg.threshold_input == "tau"
    args = study.build_parser().parse_args(["--encoder-tokens", "invariant-notau"])
    assert study._pretrain_flags(args) == ("--tokens", "invariant-notau", "--labels",
                                           "recent-cost")


def test_tau_span_study_trains_and_pretrains_on_the_tau_span_suite(tmp_path, monkeypatch):
    for cfg in _configs(tmp_path, monkeypatch, "--suite", "tau-span").values():
        assert cfg.suite == "tau-span"
    collects = []
    monkeypatch.setattr(study, "pretrained_encoder",
                        lambda store, out, commands, flags: collects.extend(commands))
    monkeypatch.setattr(study, "children_cpu", lambda: 0.0)
    args = study.build_parser().parse_args(["--suite", "tau-span"])
    study._encoder(args, tmp_path / "PointGoal")
    assert [c[c.index("--suite") + 1] for c in collects] == ["multi", "tau-span"]
    assert study.main(["--suite", "tau-span", "--report-only", "--envs", "PointGoal",
                       "--results", str(tmp_path / "results"),
                       "--out", str(tmp_path / "runs")]) == 0
    report = (tmp_path / "results" / "study.md").read_text()
    assert "training suite `tau-span`" in report and "`--suite tau-span --seed 0`" in report


def test_store_load_timing_picks_the_same_task_among_ties(tmp_path, episode):
    """Ties for "most episodes" once fell to set order (string hashing), so the store table named
    another task on each regeneration; the first by name wins now."""
    tasks = suite("train", "PointGoal", seed=0, n_tasks=6)
    store = Store(tmp_path / "store", create=True)
    rng = np.random.default_rng(0)
    with store.writer(tasks, policy="random", seed=0) as w:
        for i, task in enumerate(reversed(tasks)):
            w.write_episode(episode(task, rng, steps=5 + i))
    first = min(t.id for t in tasks)
    task, steps, seconds = study._load_seconds(tmp_path / "store", repeats=1)
    assert task == first and steps == 5 + [t.id for t in reversed(tasks)].index(first)
    assert seconds > 0


def test_cpu_hours_sum_every_piece_of_a_run_and_mark_a_ledger_bound(tmp_path):
    """The driver's ledger is charged when a process exits, so a piece killed at a session's end
    went missing (MCUP's 2M runs showed 0.21 CPU h against 0.98 wall h); the log's per-epoch
    ``time/cpu`` sums every piece, and a run logged before that column is marked as a bound."""
    run = tmp_path / "PointGoal" / "mcrpo-s0"
    train(tiny_loop(run.parent, run.name, steps=TINY_EPOCH))
    train(tiny_loop(run.parent, run.name, resume=True))  # the second piece, a new process's worth
    rows = list(csv.DictReader((run / "progress.csv").open()))
    logged = [float(r["time/cpu"]) for r in rows]
    assert len(logged) == 2 and min(logged) > 0
    assert study._cpu_seconds(study.progress(run), run.name, {}) == (
        pytest.approx(sum(logged)), True)
    row = next(line for line in study._timing(run.parent, {"mcrpo": [run]})
               if line.startswith("| mcrpo |"))
    assert "≥" not in row

    with (run / "progress.csv").open("w", newline="") as f:  # as written before the column
        writer = csv.DictWriter(f, [k for k in rows[0] if k != "time/cpu"],
                                extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    assert study._cpu_seconds(study.progress(run), run.name,
                              {"mcrpo-s0": 7.2e3}) == (7.2e3, False)
    (run.parent / study.CPU_LEDGER).write_text('{"mcrpo-s0": 7200.0}')
    row = next(line for line in study._timing(run.parent, {"mcrpo": [run]})
               if line.startswith("| mcrpo |"))
    assert "| ≥ 2.00 |" in row


def test_a_study_that_gains_a_run_evaluates_only_that_run(tmp_path, monkeypatch):
    """Each run is evaluated on its own and the evaluations reported together, so a study trained
    in pieces (one method a session) does not evaluate its finished runs again; the merged
    report is what one costar-eval of all the runs gives."""
    root = tmp_path / "PointGoal"
    first, second = root / "mcrpo-s0", root / "mcup-s0"
    train(tiny_loop(root, first.name, steps=TINY_EPOCH))
    flags = ["--episodes", "2", "--envs", "2", "--max-episode-steps", "30"]
    study._evaluate(root, "train-s0", [first], flags)
    train(tiny_loop(root, second.name, algo="mcup", steps=TINY_EPOCH))
    evaluated = []
    real_run_cli = study.run_cli
    monkeypatch.setattr(study, "run_cli", lambda cmd, quiet=False: evaluated.append(
        cmd[cmd.index("--run") + 1]) or real_run_cli(cmd, quiet))
    merged = study._evaluate(root, "train-s0", [first, second], flags)
    assert evaluated == [str(second)]
    assert merged["runs"] == [str(first), str(second)]
    assert {r["method"] for r in merged["pooled"]} == {"mcrpo", "mcup"}
    joint = tmp_path / "joint"
    real_run_cli(["costar-eval", "--run", str(first), str(second), *flags, "--out", str(joint)],
                 quiet=True)
    assert merged["per_run"] == json.loads((joint / "eval.json").read_text())["per_run"]
    assert (root / "eval" / "train-s0" / "training_curves.png").stat().st_size > 0
