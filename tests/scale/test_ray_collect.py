"""costar-collect --backend ray on a local two-CPU Ray cluster: same data as the local backend,
verified stores, and a killed worker that leaves a recoverable store and a report of short tasks."""

from __future__ import annotations

import hashlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from costar_data.collect import Recipe, cli, collect_all
from costar_data.store import Store
from costar_data.store.recovery import partial_in_use, recover_store
from costar_data.store.verify import verify_store

if TYPE_CHECKING:
    from conftest import LocalRay

TASKS = ("PointGoal:A>B@500:tau=20", "PointGoal:B:tau=25")
# A closed chunk holds one whole 1000-step PointGoal episode (~60 kB); the header is ~2 kB.
EPISODE_BYTES = 40_000


def _recipe(store: Path, **kw: object) -> Recipe:
    base = {"env": "PointGoal", "tasks": TASKS, "episodes": 2, "store": str(store), "seed": 7}
    base.update(kw)
    return Recipe(**base)


def _cli(module: str, *args: str, env: dict[str, str] | None = None
         ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          timeout=300, env=env)


def _episode_digests(store_dir: Path) -> dict[str, list[str]]:
    """Per task, a sorted digest of every episode's arrays (segment order does not matter)."""
    store = Store(store_dir)
    out = {}
    for task in TASKS:
        data = store.load(task)
        digests = []
        for episode in np.unique(data["episode"]):
            rows = data["episode"] == episode
            digest = hashlib.sha256()
            for name in ("obs", "action", "reward", "next_obs", "cost", "threshold"):
                digest.update(data[name][rows].tobytes())
            digests.append(digest.hexdigest())
        out[task] = sorted(digests)
    return out


def test_ray_cli_matches_the_local_backend_and_verifies(ray_cluster: LocalRay,
                                                       tmp_path: Path) -> None:
    run = _cli("costar_data.collect.cli", "--env", "PointGoal", "--tasks", ",".join(TASKS),
               "--episodes", "2", "--seed", "7", "--workers", "2", "--backend", "ray",
               "--address", ray_cluster.address, "--store", str(tmp_path / "ray"), "--quiet",
               env=ray_cluster.env)
    assert run.returncode == 0, run.stderr
    assert "collected 4 episodes (4000 steps) of 2 tasks" in run.stdout
    collect_all(_recipe(tmp_path / "local"), progress=False)

    ray_store, local_store = Store(tmp_path / "ray"), Store(tmp_path / "local")
    for task in TASKS:
        assert ray_store.episodes(task).num_rows == local_store.episodes(task).num_rows == 2
    assert _episode_digests(tmp_path / "ray") == _episode_digests(tmp_path / "local")
    segments = sorted((tmp_path / "ray" / "segments").glob("*.mcap"))
    assert len(segments) == 2 and len({s.name.split("-")[2] for s in segments}) == 2  # 2 pids
    verify = _cli("costar_data.store.cli", "verify", str(tmp_path / "ray"))
    assert verify.returncode == 0, verify.stderr
    assert "2 ok, 0 with problems" in verify.stdout


def _kill_first_worker_with_an_episode(segments: Path, killed: dict[str, Path]) -> None:
    deadline = time.time() + 120
    while time.time() < deadline:
        partials = list(segments.glob("*.mcap.partial")) if segments.exists() else []
        for partial in partials:
            if partial.stat().st_size > EPISODE_BYTES:
                time.sleep(0.05)  # let the chunk being written land whole
                os.kill(int(partial.name.split("-")[2]), signal.SIGKILL)
                killed["partial"] = partial
                return
        time.sleep(0.01)


@pytest.mark.expensive
def test_killed_ray_worker_leaves_a_recoverable_store(ray_cluster: LocalRay, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    store_dir = tmp_path / "s"
    killed: dict[str, Path] = {}
    killer = threading.Thread(target=_kill_first_worker_with_an_episode,
                              args=(store_dir / "segments", killed), daemon=True)
    killer.start()
    code = cli.main(["--env", "PointGoal", "--tasks", ",".join(TASKS), "--episodes", "8",
                     "--seed", "7", "--workers", "2", "--backend", "ray", "--store",
                     str(store_dir), "--quiet"])  # joins the test's cluster (ray.init done)
    killer.join()
    out, err = capsys.readouterr()

    assert "partial" in killed, "no worker wrote an episode to kill"
    assert code == 1
    collected = int(re.search(r"collected (\d+) episodes", out).group(1))
    error = next(line for line in err.splitlines() if line.startswith("costar-collect: error:"))
    assert "1 of 2 collector workers lost (worker " in error and "costar-data recover" in error
    short = {task: (int(got), int(n)) for task, got, n in re.findall(r"(\S+) (\d+)/(\d+)", error)}
    assert short and set(short) <= set(TASKS)
    assert sum(n - got for got, n in short.values()) == 16 - collected
    reported = {task: short.get(task, (8, 8))[0] for task in TASKS}

    deadline = time.time() + 30  # the dead worker's lock goes when its process is reaped
    while partial_in_use(killed["partial"]) and time.time() < deadline:
        time.sleep(0.1)
    assert any(r.problem and "crashed writer" in r.problem for r in verify_store(store_dir))
    recovered = recover_store(store_dir / "segments")
    assert len(recovered) == 1 and recovered[0].partial == killed["partial"]
    assert recovered[0].kept >= 1 and recovered[0].lost <= 1  # at most the unfinished episode

    store = Store(store_dir)
    for task in TASKS:  # every episode the driver was told about is in the store
        assert store.episodes(task).num_rows >= reported[task]
    assert store.episodes().num_rows <= collected + 1  # + one written, not yet reported
    verify = _cli("costar_data.store.cli", "verify", str(store_dir))
    assert verify.returncode == 0, verify.stderr


def test_an_error_in_a_ray_worker_is_one_line(ray_cluster: LocalRay, tmp_path: Path) -> None:
    recipe = _recipe(tmp_path / "s", workers=2, backend="ray", policy="checkpoint:/nonexistent.pt")
    with pytest.raises(RuntimeError) as error:
        collect_all(recipe, progress=False)
    message = str(error.value)
    assert "\n" not in message and "nonexistent" in message and "lost" not in message


@pytest.mark.parametrize(
    ("kw", "message"),
    [({"backend": "spark"}, "backend 'spark': expected one of local, ray"),
     ({"address": "auto"}, "address 'auto': only used with backend = 'ray'")],
)
def test_bad_backend_settings_are_clear(kw: dict[str, str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Recipe(env="PointGoal", **kw)


def test_unreachable_head_fails_fast(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="ray is not installed (pip install 'costar_data[ray]')")
    run = _cli("costar_data.collect.cli", "--backend", "ray", "--address", "127.0.0.1:1",
               "--store", str(tmp_path / "s"), "--quiet")
    assert run.returncode == 1
    assert "no Ray head answers at 127.0.0.1:1" in run.stderr


@pytest.mark.expensive
def test_ray_cli_without_address_runs_a_private_instance(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="ray is not installed (pip install 'costar_data[ray]')")
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    run = _cli("costar_data.collect.cli", "--env", "PointGoal", "--tasks", TASKS[0],
               "--episodes", "2", "--workers", "2", "--backend", "ray", "--store",
               str(tmp_path / "s"), "--quiet", env=env | {"RAY_USAGE_STATS_ENABLED": "0"})
    assert run.returncode == 0, run.stderr
    assert "collected 2 episodes (2000 steps) of 1 tasks" in run.stdout
    assert len(list((tmp_path / "s" / "segments").glob("*.mcap"))) == 2
