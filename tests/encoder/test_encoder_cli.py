"""costar-pretrain-encoder: one real subprocess run, every bad input as one line + exit 1, and
argparse's usage errors with its exit 2."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from costar_data.encoder import EncoderConfig, PretrainConfig, load
from costar_data.encoder.cli import build_parser, main

SMALL_FLAGS = ["--window", "8", "--width", "16", "--heads", "2", "--layers", "1", "--ff-width",
               "32", "--residual-hidden", "16", "--z-dim", "4", "--groups", "2",
               "--eval-windows", "4", "--prototype-windows", "4", "--quiet"]


def test_console_script_trains_and_writes_outputs(train_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "costar_data.encoder.cli", "--store", str(train_store), "--out",
         str(out), "--steps", "3", "--no-residual", *SMALL_FLAGS],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pretrained transformer (no residual) on 4 ")
    assert {p.name for p in out.iterdir()} == {"encoder.pt", "metrics.csv", "curves.png",
                                               "z_pca.png"}
    encoder = load(out / "encoder.pt")
    assert encoder.residual is None and encoder.config.window == 8
    assert encoder.metadata["metrics"]["pretrain_config"]["steps"] == 3


def test_threads_sets_torchs_intra_op_threads(train_store: Path, tmp_path: Path) -> None:
    before = torch.get_num_threads()
    try:
        code = main(["--store", str(train_store), "--out", str(tmp_path / "run"), "--steps",
                     "2", "--threads", "1", *SMALL_FLAGS])
        assert code == 0 and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_every_config_field_has_a_flag_with_its_help() -> None:
    text = build_parser().format_help()
    for cls in (PretrainConfig, EncoderConfig):
        for field in cls.__dataclass_fields__.values():
            negated = field.type == "bool" and field.default
            flag = f"--no-{field.name}" if negated else f"--{field.name}"
            assert flag.replace("_", "-") in text
            assert field.metadata["help"].split()[0] in text


@pytest.mark.parametrize(("argv", "message"), [
    (["--steps", "0"], "steps = 0: expected an integer >= 1"),
    (["--heads", "3"], "heads = 3: expected a divisor of width=32"),
    (["--batch-tasks", "1"], "batch_tasks = 1: expected an integer >= 2"),
    (["--eval-windows", "3"], "eval_windows = 3: expected an even integer >= 2"),
    (["--threads", "0"], "--threads 0: expected an integer >= 1"),
])
def test_bad_flags_fail_in_one_line(argv: list[str], message: str, capsys, tmp_path) -> None:
    assert _exit_code(["--out", str(tmp_path / "out"), *argv]) == 1
    _assert_one_line(capsys.readouterr().err, message)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["--arch", "rnn"], "argument --arch: invalid choice: 'rnn'"),
    (["--steps", "many"], "argument --steps: invalid int value: 'many'"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_unusable_command_lines_exit_2_as_argparse_does(argv: list[str], message: str, capsys,
                                                        tmp_path) -> None:
    assert _exit_code(["--out", str(tmp_path / "out"), *argv]) == 2
    *usage, last = capsys.readouterr().err.strip().splitlines()
    assert usage[0].startswith("usage: costar-pretrain-encoder")
    assert last.startswith("costar-pretrain-encoder: error: ") and message in last
    assert not (tmp_path / "out").exists()


def _exit_code(argv: list[str]) -> int | str | None:
    """main's return value, or the status argparse exits with."""
    try:
        return main(argv)
    except SystemExit as exit_info:
        return exit_info.code


def _assert_one_line(err: str, message: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("costar-pretrain-encoder: error: "), err
    assert message in lines[0]


def _bad_stores(train_store: Path, one_task_store: Path, tmp_path: Path) -> list[tuple]:
    not_a_store = tmp_path / "plain"
    not_a_store.mkdir()
    cases = [
        ([str(tmp_path / "missing")], "no such directory"),
        ([str(not_a_store)], "not a store: no segments/ directory"),
        ([str(one_task_store)], "1 task(s) with episodes; contrastive training needs at least 2"),
        ([str(train_store), "--batch-tasks", "9"], "has only 8 constraint labels"),  # 4 τ × A, B
        ([str(train_store), "--tokens", "invariant-notau"],
         "invariant-notau tokens do not show τ"),  # with labels that need τ
    ]
    if not torch.cuda.is_available():
        cases.append(([str(train_store), "--device", "cuda"], "no CUDA device is available"))
    return cases


def test_bad_stores_fail_in_one_line(train_store: Path, one_task_store: Path, tmp_path: Path,
                                     capsys) -> None:
    for argv, message in _bad_stores(train_store, one_task_store, tmp_path):
        assert _exit_code(["--store", *argv, "--out", str(tmp_path / "out"), *SMALL_FLAGS]) == 1
        _assert_one_line(capsys.readouterr().err, message)
        assert not (tmp_path / "out").exists()


def test_skip_damaged_trains_on_the_rest_and_names_what_it_left_out(train_store: Path,
                                                                     tmp_path: Path,
                                                                     capsys) -> None:
    store = tmp_path / "store"
    shutil.copytree(train_store, store)
    (segment,) = (store / "segments").glob("*.mcap")
    damaged = store / "segments" / "zz-cut.mcap"
    damaged.write_bytes(segment.read_bytes()[: segment.stat().st_size // 2])
    argv = ["--store", str(store), "--out", str(tmp_path / "out"), "--steps", "2", *SMALL_FLAGS]
    assert _exit_code(argv) == 1
    _assert_one_line(capsys.readouterr().err, "zz-cut.mcap")
    assert not (tmp_path / "out").exists()

    assert _exit_code([*argv, "--skip-damaged"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "left out damaged segment zz-cut.mcap" in err[0]
    fingerprint = load(tmp_path / "out" / "encoder.pt").metadata["store"]
    assert fingerprint["segments"] == 1 and fingerprint["bytes"] == segment.stat().st_size
    assert damaged.stat().st_size == segment.stat().st_size // 2  # nothing stored is rewritten
