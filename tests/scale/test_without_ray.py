"""Without Ray installed, ``--backend ray`` fails in one line saying what to install, before
anything is created (both commands that take it)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.parametrize(("module", "args", "status"), [
    ("costar_data.collect.cli", ["--quiet"], 1),
    ("costar_data.rl.cli", ["--algo", "mcrpo", "--out", "{tmp}/r"], 1),
])
def test_ray_backend_without_ray_fails_in_one_line(tmp_path: Path, module: str,
                                                   args: list[str], status: int) -> None:
    argv = ["--backend", "ray", "--store", f"{tmp_path}/s",
            *(a.format(tmp=tmp_path) for a in args)]
    code = ("import sys; sys.modules['ray'] = None\n"
            f"from {module} import main\n"
            f"sys.exit(main({argv!r}))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == status
    assert run.stderr.strip().count("\n") == 0 and "Traceback" not in run.stderr
    assert "needs Ray" in run.stderr and "pip install" in run.stderr
    assert not any(tmp_path.iterdir())  # no store, no run directory
