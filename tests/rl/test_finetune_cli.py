"""costar-finetune checks before it creates anything, reuses a finished run, and stops on Ctrl-C
in one line with the --resume hint (issue 12, points 2, 8, 9 and 13)."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time

import pytest

from costar_data.rl.cli import main
from costar_data.rl.run.checkpoint import load_checkpoint, save_checkpoint

SMALL = ["--envs", "2", "--no-progress", "--max-episode-steps", "50", "--steps-per-epoch", "400",
         "--update-iters", "1", "--hidden-sizes", "16"]


def _run(capsys, *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(("flags", "expected"), [
    (["--algo", "costar", "--encoder", "{tmp}/missing.pt"], "missing.pt: no such encoder"),
    (["--algo", "mcrpo", "--suite", "ood-thresh"],
     "suite 'ood-thresh': expected one of train, ood-cost, ood-threshold, multi"),
    (["--algo", "mcrpo", "--suite", "SwimmerVelocity:half@500:tau=20"], "not a PointGoal task"),
    (["--algo", "costar", "--encoder", "{tmp}/junk.pt"],
     "junk.pt: damaged or not a torch checkpoint: expected an encoder checkpoint"),
])
def test_bad_input_creates_nothing(tmp_path, capsys, flags, expected):
    (tmp_path / "junk.pt").write_bytes(b"PK\x03\x04 not really a zip")
    store, out = tmp_path / "store", tmp_path / "run"
    code, _, err = _run(capsys, "--store", store, "--out", out, *SMALL,
                        *(f.format(tmp=tmp_path) for f in flags))
    (line,) = err.splitlines()
    assert code == 1 and line.startswith("costar-finetune: error: ") and expected in line
    assert "pop from empty list" not in line
    assert not store.exists() and not out.exists()


def test_the_encoders_sizes_are_checked_before_anything_is_made(tmp_path, capsys, encoder_path):
    # the fixture encoder is PointGoal-sized (obs 44): CarGoal's observation differs
    code, _, err = _run(capsys, "--store", tmp_path / "store", "--out", tmp_path / "run",
                        "--env", "CarGoal", "--encoder", encoder_path, *SMALL)
    assert code == 1 and "trained with obs_dim 44" in err
    assert not (tmp_path / "store").exists() and not (tmp_path / "run").exists()


def test_a_finished_run_is_reused_and_a_different_one_refused(tmp_path, capsys):
    args = ["--store", tmp_path / "store", "--out", tmp_path / "run", "--algo", "mcrpo",
            "--steps", "400", *SMALL]
    assert _run(capsys, *args)[0] == 0
    segments = sorted((tmp_path / "store" / "segments").iterdir())
    ckpt = (tmp_path / "run" / "checkpoint.pt").read_bytes()

    code, out, err = _run(capsys, *args)
    assert code == 0 and err == ""
    assert "already holds this run, finished (1 epochs, 400 env steps" in out
    assert sorted((tmp_path / "store" / "segments").iterdir()) == segments  # nothing appended
    assert (tmp_path / "run" / "checkpoint.pt").read_bytes() == ckpt

    code, _, err = _run(capsys, *args[:-len(SMALL)], *SMALL[:-2], "--hidden-sizes", "8")
    assert code == 1 and "a run is already there (settings differ: rl)" in err
    assert "--resume" in err

    # a run saved before an RL field existed (here the crpo_lambda_* ones) is still this run:
    # the missing fields read as their defaults
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    for name in ("crpo_lambda_lr", "crpo_lambda_init", "crpo_step"):
        del state["config"]["rl"][name]
    save_checkpoint(tmp_path / "run", {k: v for k, v in state.items() if k != "format"})
    code, out, err = _run(capsys, *args)
    assert code == 0 and err == "" and "nothing to do" in out, err


def test_a_resume_that_changes_rl_settings_says_so_in_one_line(tmp_path, capsys):
    args = ["--store", tmp_path / "store", "--out", tmp_path / "run", "--algo", "mcrpo", *SMALL]
    assert _run(capsys, *args, "--steps", "400")[0] == 0
    code, _, err = _run(capsys, *args, "--steps", "800", "--resume")  # more steps: no notice
    assert code == 0 and "differ" not in err
    code, _, err = _run(capsys, *args, "--steps", "1200", "--resume", "--crpo-step", "cost-first")
    (notice,) = [line for line in err.splitlines() if "differ" in line]
    assert code == 0 and notice.endswith("rl.crpo_step: 'mixed' → 'cost-first'"), err
    code, _, err = _run(capsys, *args, "--steps", "1600", "--resume", "--crpo-step", "lagrangian")
    last = err.splitlines()[-1]  # a checkpoint without multipliers cannot go on as lagrangian
    assert code == 1 and "checkpoint.pt: CRPO state: no Lagrange multipliers" in last, err


def test_a_pid_lagrangian_run_resumes_from_its_checkpoint(tmp_path, capsys):
    args = ["--store", tmp_path / "store", "--out", tmp_path / "run", "--algo", "mcrpo", *SMALL,
            "--crpo-step", "pid-lagrangian"]
    assert _run(capsys, *args, "--steps", "400")[0] == 0
    code, _, err = _run(capsys, *args, "--steps", "800", "--resume")
    assert code == 0, err  # the PID state came back through a weights-only checkpoint load
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")["algo"]["lagrange"]
    assert state["integral"].shape == (8,) and len(state["history"]) == 8  # the train suite
    code, _, err = _run(capsys, *args[:-1], "lagrangian", "--steps", "1200", "--resume")
    assert code == 1 and "checkpoint.pt: saved state: PID Lagrange multipliers" in err, err


def test_a_second_run_in_a_live_runs_directory_is_refused(tmp_path, capsys):
    args = ["--store", tmp_path / "store", "--out", tmp_path / "run", "--algo", "mcrpo", *SMALL]
    assert _run(capsys, *args, "--steps", "400")[0] == 0
    before = (tmp_path / "run" / "progress.csv").read_bytes()
    with (tmp_path / "run" / "run.lock").open("ab") as live:  # as a live run holds it
        fcntl.flock(live, fcntl.LOCK_EX | fcntl.LOCK_NB)
        code, _, err = _run(capsys, *args, "--steps", "800", "--resume")
    assert code == 1 and err.strip().endswith(
        "another costar-finetune is running in this run directory; stop it first or choose "
        "another --out"), err
    assert len(err.strip().splitlines()) == 1
    assert (tmp_path / "run" / "progress.csv").read_bytes() == before
    assert _run(capsys, *args, "--steps", "800", "--resume")[0] == 0  # released: it goes on


def test_ctrl_c_prints_one_line_with_the_resume_hint(tmp_path):
    out = tmp_path / "run"
    argv = ["--store", str(tmp_path / "store"), "--out", str(out), "--algo", "mcrpo",
            "--steps", "40000", *SMALL]
    # SIGINT back to its default in the child: a shell's background job (`pytest &`) starts with
    # it ignored, and Python then leaves it ignored, so the Ctrl-C under test would never arrive
    proc = subprocess.Popen([sys.executable, "-m", "costar_data.rl.cli", *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        for _ in range(1200):  # until the first epoch's checkpoint is there (or it died)
            if (out / "checkpoint.pt").exists() or proc.poll() is not None:
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    (line,) = err.strip().splitlines()
    assert line.startswith("costar-finetune: interrupted; ") and "Traceback" not in err
    assert f"{out / 'checkpoint.pt'} holds epoch " in line and "--resume" in line


def test_ctrl_c_before_the_first_epoch_says_there_is_nothing_to_resume(tmp_path, capsys,
                                                                       monkeypatch):
    def interrupted(cfg):
        raise KeyboardInterrupt

    monkeypatch.setattr("costar_data.rl.cli.train", interrupted)
    code, _, err = _run(capsys, "--store", tmp_path / "s", "--out", tmp_path / "r",
                        "--algo", "mcrpo", *SMALL)
    (line,) = err.splitlines()
    assert code == 130 and "nothing to resume" in line

