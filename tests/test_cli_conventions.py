"""What every one of the five commands does the same way: exit codes (2 usage, 1 data or runtime
errors, 130 Ctrl-C), --help showing defaults without RST markup or unmeasured timings, and the
README saying so, and saying what is true about installing torch (issue 12, points 1, 4, 8, 11,
12)."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from costar_data.collect import cli as collect_cli
from costar_data.encoder import cli as encoder_cli
from costar_data.rl import cli as finetune_cli
from costar_data.rl.evaluation import cli as eval_cli
from costar_data.store import cli as store_cli

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()

# prog -> (its main, its parser factory)
CLIS: dict[str, tuple[Callable[..., int], Callable[[], argparse.ArgumentParser]]] = {
    "costar-data": (store_cli.main, store_cli._parser),
    "costar-collect": (collect_cli.main, collect_cli.build_parser),
    "costar-pretrain-encoder": (encoder_cli.main, encoder_cli.build_parser),
    "costar-finetune": (finetune_cli.main, finetune_cli.build_parser),
    "costar-eval": (eval_cli.main, eval_cli.build_parser),
}


def _parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """The parser and its subcommands' parsers."""
    out = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            out += list(action.choices.values())
    return out


def _exit(main: Callable[..., int], argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as done:
        return int(done.code or 0)


@pytest.mark.parametrize("prog", CLIS)
def test_help_shows_every_default_and_no_markup_or_timings(prog):
    for parser in _parsers(CLIS[prog][1]()):
        text = parser.format_help()
        assert "``" not in text and ":func:" not in text and ":class:" not in text, text
        # no durations: "40-60 s", "2 minutes", "about a minute"
        assert not re.search(r"\d\s*(?:-|–|to)?\s*\d*\s*(?:s|sec|seconds|min|minutes?)\b", text)
        assert "a minute" not in text
        for action in parser._actions:
            flags = action.option_strings
            switch = action.nargs == 0 and not isinstance(action, argparse.BooleanOptionalAction)
            if not flags or action.required or action.help == argparse.SUPPRESS or switch:
                continue  # positionals, required flags, --help, on/off switches
            assert "default" in (action.help or ""), f"{prog} {flags[0]}: {action.help!r}"


USAGE_ERRORS = {
    "costar-data": ["info", "--bogus"],
    "costar-collect": ["--episodes", "many"],
    "costar-pretrain-encoder": ["--arch", "rnn"],
    "costar-finetune": ["--bogus"],
    "costar-eval": ["--episodes", "x", "--run", "r"],
}


@pytest.mark.parametrize("prog", CLIS)
def test_a_command_line_argparse_rejects_exits_2(prog, capsys):
    assert _exit(CLIS[prog][0], USAGE_ERRORS[prog]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: {prog}") and re.search(rf"^{prog}( \w+)?: error: ", err, re.M)


def _data_errors(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """A bad input per command, and what its one line must name."""
    return {
        "costar-data": (["info", str(tmp / "nowhere")], str(tmp / "nowhere")),
        "costar-collect": ([str(tmp / "missing.toml")], "missing.toml: recipe file not found"),
        "costar-pretrain-encoder": (["--store", str(tmp / "nowhere"), "--out", str(tmp / "o")],
                                    "no such directory"),
        "costar-finetune": (["--algo", "mcrpo", "--suite", "ood-thresh", "--store",
                             str(tmp / "s"), "--out", str(tmp / "o")], "suite 'ood-thresh'"),
        "costar-eval": (["--run", str(tmp / "nothing"), "--out", str(tmp / "o")],
                        "no run checkpoint"),
    }


@pytest.mark.parametrize("prog", CLIS)
def test_bad_data_exits_1_in_one_line_creating_nothing(prog, tmp_path, capsys):
    argv, named = _data_errors(tmp_path)[prog]
    assert _exit(CLIS[prog][0], argv) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"{prog}: error: ") and named in line
    assert not any(tmp_path.iterdir())


# what each command's work is, to be interrupted: (module attribute, argv)
_WORK = {
    "costar-data": (store_cli, "export_parquet", ["export", "{tmp}/s", "{tmp}/x.parquet"]),
    "costar-collect": (collect_cli, "collect_all", ["--store", "{tmp}/s", "--quiet"]),
    "costar-pretrain-encoder": (encoder_cli, "pretrain", ["--out", "{tmp}/o", "--quiet"]),
    "costar-finetune": (finetune_cli, "train", ["--algo", "mcrpo", "--store", "{tmp}/s",
                                                "--out", "{tmp}/o"]),
    "costar-eval": (eval_cli, "load_policy", ["--run", "{tmp}/r"]),
}


@pytest.mark.parametrize("prog", CLIS)
def test_ctrl_c_is_one_line_and_exit_130(prog, tmp_path, capsys, monkeypatch):
    (tmp_path / "s" / "segments").mkdir(parents=True)
    module, name, argv = _WORK[prog]

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(module, name, interrupted)
    code = _exit(CLIS[prog][0], [a.format(tmp=tmp_path) for a in argv])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == 130 and line.startswith(f"{prog}: interrupted")


def test_the_readme_states_the_exit_code_rule():
    section = README[README.index("## Exit status"):]
    section = section[:section.index("\n## ", 1)]
    assert "All five commands" in section
    for code, meaning in (("`1`", "bad"), ("`2`", "argparse"), ("`130`", "Ctrl-C")):
        assert code in section and meaning in section
    assert "--resume" in section


def test_install_text_says_what_pip_install_torch_gives():
    cpu_index = "--index-url https://download.pytorch.org/whl/cpu"
    assert cpu_index in README and "CUDA build" in README
    assert "so no multi-GB CUDA download" not in README
    pyproject = (REPO / "pyproject.toml").read_text()
    assert "download.pytorch.org/whl/cpu" in pyproject
    assert "Install the CPU build first (`pip install torch==2.13.0`)" not in pyproject
    ci = (REPO / ".ci" / "run").read_text()
    assert "Installs the CPU build of torch" not in ci
    test_command = next(line for line in README.splitlines()
                        if line.startswith(". .venv/bin/activate && pip install torch"))
    assert test_command in ci.splitlines()  # CI runs the README's command verbatim


def test_readme_examples_write_only_under_ignored_paths():
    """A Parquet export example writes into the checkout: under an ignored path, so following
    the README leaves `git status` clean (a Minari export writes to Minari's own folder)."""
    outputs = re.findall(r"^costar-data export .*--format parquet (\S+)", README, re.M)
    assert outputs
    for path in outputs:
        ignored = subprocess.run(["git", "check-ignore", "-q", path], cwd=REPO)
        assert ignored.returncode == 0, f"{path} is not ignored by .gitignore"


def test_every_console_script_answers_help():
    for module in ("costar_data.store.cli", "costar_data.collect.cli",
                   "costar_data.encoder.cli", "costar_data.rl.cli",
                   "costar_data.rl.evaluation.cli"):
        done = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 0 and done.stdout.startswith("usage: ")
