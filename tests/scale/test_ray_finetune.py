"""costar-finetune --backend ray on a local two-CPU Ray cluster: the envs split over rollout
workers draw the tasks the local backend's envs draw, the learner's normaliser sees every step,
finetuned encoder weights reach the workers, and a killed worker stops the run in one line and
leaves a store that --resume completes without loss or duplicates."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
import torch
from tiny_runs import tiny_loop, tiny_rl

from costar_data.encoder import load
from costar_data.rl.cli import main as finetune_main
from costar_data.rl.config import RLConfig
from costar_data.rl.loop import LoopConfig, train
from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.context import ContextOptions
from costar_data.rl.rollout.ray_backend import RolloutWorkerLostError, _RolloutActor
from costar_data.rl.rollout.worker import WorkerEpoch, WorkerSpec, split_envs
from costar_data.rl.run.checkpoint import PENDING_NAME, load_checkpoint
from costar_data.store import Store
from costar_data.store.recovery import partial_in_use
from costar_data.store.verify import verify_store
from costar_data.tasks import suite

if TYPE_CHECKING:
    from conftest import LocalRay

EPISODE = 100  # steps per episode (max_episode_steps)
EPOCH = 600  # env steps per epoch: 3 envs × 200 steps = 2 episodes per env


def _cfg(tmp_path: Path, name: str, **overrides: object) -> LoopConfig:
    """A tiny run on 3 envs with its own store per name."""
    base = {"store": str(tmp_path / f"{name}-store"), "steps": 2 * EPOCH, "envs": 3,
            "max_episode_steps": EPISODE, "rl": tiny_rl(steps_per_epoch=EPOCH)}
    return tiny_loop(tmp_path, f"{name}-run", **(base | overrides))


def _tasks_by_generation(store_dir: Path) -> dict[int, Counter[str]]:
    episodes = Store(store_dir).episodes()
    out: dict[int, Counter[str]] = {}
    for generation, task in zip(episodes.column("generation").to_pylist(),
                                episodes.column("task").to_pylist(), strict=True):
        out.setdefault(generation, Counter())[task] += 1
    return out


def test_split_envs_covers_every_env_once() -> None:
    assert split_envs(16, 2) == [(0, 8), (8, 8)]
    assert split_envs(5, 3) == [(0, 2), (2, 2), (4, 1)]
    with pytest.raises(ValueError, match="workers 4: expected 1 to envs"):
        split_envs(3, 4)


def test_ray_run_draws_the_local_tasks_and_counts_every_step(ray_cluster: LocalRay,
                                                           tmp_path: Path) -> None:
    ray_run = train(_cfg(tmp_path, "ray", backend="ray", workers=2))
    local_run = train(_cfg(tmp_path, "local"))

    assert ray_run.epochs == local_run.epochs == 2
    assert all(r.problem is None for r in verify_store(tmp_path / "ray-store"))
    assert not list((tmp_path / "ray-store" / "segments").glob("*.partial"))
    assert len(ray_run.segments) == 4  # one segment per worker per epoch
    pids = {name.split("-")[2] for name in ray_run.segments}
    assert len(pids) == 2 and str(os.getpid()) not in pids  # written by the two actors
    # env i of the split draws the tasks env i of the local run draws, epoch by epoch
    assert _tasks_by_generation(tmp_path / "ray-store") == \
        _tasks_by_generation(tmp_path / "local-store")
    assert sum(_tasks_by_generation(tmp_path / "ray-store")[1].values()) == 6
    # the learner's normaliser holds every input of every worker, as the local one does
    for run in (ray_run, local_run):
        state = load_checkpoint(run.checkpoint)
        assert float(state["policy"]["norm.count"]) == 2 * EPOCH
    assert "charts/cost_step_fraction" in ray_run.last


def test_ray_finetune_mode_tags_each_epoch_with_the_broadcast_encoder(
        ray_cluster: LocalRay, tmp_path: Path, encoder_path: Path) -> None:
    cfg = _cfg(tmp_path, "ray", algo="costar", encoder=str(encoder_path),
               encoder_mode="finetune", finetune_steps=3, finetune_groups=2, suite="multi",
               backend="ray", workers=2)
    result = train(cfg)
    episodes = Store(tmp_path / "ray-store").episodes()
    hashes = {g: set() for g in (1, 2)}
    for generation, digest in zip(episodes.column("generation").to_pylist(),
                                  episodes.column("encoder_hash").to_pylist(), strict=True):
        hashes[generation].add(digest)
    tuned = load(tmp_path / "ray-run" / "encoders" / "epoch_0001.pt")
    assert hashes == {1: {load(encoder_path).hash}, 2: {tuned.hash}}
    assert "encoder/loss" in result.last


def test_a_rollout_actor_acts_with_the_weights_it_is_sent(tmp_path: Path,
                                                          encoder_path: Path) -> None:
    """The actor class itself, in this process: broadcast policy and encoder are loaded."""
    encoder = load(encoder_path)
    rl = RLConfig(hidden_sizes=(16,))
    spec = WorkerSpec(store=str(tmp_path / "store"), tasks=tuple(suite("train", "PointGoal")),
                      first_env=1, num_envs=2, steps=50, seed=3, start_epoch=0, vector="sync",
                      max_episode_steps=EPISODE, policy_id="costar:test")
    actor = _RolloutActor(spec, {"obs": 44, "context": 4, "act": 2}, rl, encoder, threads=1,
                          options=ContextOptions(z_lag=1))
    policy = ActorCritic(44, 4, 2, rl)
    new_encoder = load(encoder_path)
    with torch.no_grad():
        for p in (*policy.parameters(), *new_encoder.parameters()):
            p.add_(torch.randn_like(p))
    actor.open_segment(1, new_encoder.hash)
    items = list(actor.collect(1, policy.state_dict(), new_encoder.state_dict()))
    actor.close()

    assert sum(i for i in items if isinstance(i, int)) == 100
    epoch = items[-1]
    assert isinstance(epoch, WorkerEpoch) and epoch.rollout.x.shape == (50, 2, 48)
    for name, value in policy.actor.state_dict().items():
        assert torch.equal(actor.worker.stepper.ac.actor.state_dict()[name], value), name
    for name, value in new_encoder.state_dict().items():
        assert torch.equal(actor.encoder.state_dict()[name], value), name
    # the epoch's own input statistics travel back for the learner to merge
    assert epoch.norm is not None and float(epoch.norm.count) == 100
    assert float(actor.worker.stepper.ac.norm.count) == 100 + float(policy.norm.count)


def _kill_a_worker_in_epoch_two(out: Path, killed: dict[str, Path]) -> None:
    """SIGKILL the actor writing the first epoch-2 segment, once it holds an episode."""
    deadline = time.time() + 600  # a loaded machine takes minutes to reach epoch 2
    while time.time() < deadline:
        pending = out / PENDING_NAME
        if (out / "checkpoint.pt").exists() and pending.exists():
            try:
                rows = json.loads(pending.read_text())["segments"]
            except (OSError, ValueError):
                rows = []
            for row in rows:
                partial = Path(row["partial"])
                if partial.exists() and partial.stat().st_size > 15_000:  # 2+ episodes
                    time.sleep(0.05)
                    os.kill(int(partial.name.split("-")[2]), signal.SIGKILL)
                    killed["partial"] = partial
                    return
        time.sleep(0.01)


@pytest.mark.expensive
def test_killed_rollout_worker_stops_in_one_line_and_resume_completes(
        ray_cluster: LocalRay, tmp_path: Path) -> None:
    epoch = 5 * EPOCH  # 10 episodes per env: long enough to be killed in the middle
    cfg = _cfg(tmp_path, "ray", backend="ray", workers=2, steps=3 * epoch,
               rl=tiny_rl(steps_per_epoch=epoch))
    out, store_dir = Path(cfg.out), Path(cfg.store)
    killed: dict[str, Path] = {}
    killer = threading.Thread(target=_kill_a_worker_in_epoch_two, args=(out, killed),
                              daemon=True)
    killer.start()
    with pytest.raises(RolloutWorkerLostError) as error:
        train(cfg)
    killer.join()
    message = str(error.value)
    assert "partial" in killed, "no worker wrote an epoch-2 episode to kill"
    assert "\n" not in message
    assert "rollout worker" in message and "of 2 lost in epoch 2" in message
    assert "holds epoch 1" in message and "--resume" in message
    kept = load_checkpoint(out / "checkpoint.pt")["segments"]
    assert len(kept) == 2
    generations = Counter(Store(store_dir).episodes().column("generation").to_pylist())
    assert generations[1] == 30  # epoch 2: at most the survivor's segment, if it closed in time

    deadline = time.time() + 30  # the actors' locks go when their processes are reaped
    partials = list((store_dir / "segments").glob("*.partial"))
    while any(partial_in_use(p) for p in partials) and time.time() < deadline:
        time.sleep(0.1)
    assert killed["partial"] in partials

    result = train(LoopConfig(**{**cfg.to_dict(), "rl": cfg.rl, "resume": True}))
    episodes = Store(store_dir).episodes()
    assert not list((store_dir / "segments").glob("*.partial"))
    assert result.segments[:2] == kept and len(result.segments) == 6
    assert sorted(set(episodes.column("segment").to_pylist())) == sorted(result.segments)
    assert sorted(episodes.column("generation").to_pylist()) == sorted([1, 2, 3] * 30)
    assert all(r.problem is None for r in verify_store(store_dir))
    assert float(load_checkpoint(result.checkpoint)["policy"]["norm.count"]) == 3 * epoch


def test_a_local_run_resumes_on_ray_workers(ray_cluster: LocalRay, tmp_path: Path) -> None:
    first = _cfg(tmp_path, "run", steps=EPOCH)  # one epoch, locally
    train(first)
    resumed = train(LoopConfig(**{**first.to_dict(), "rl": first.rl, "steps": 2 * EPOCH,
                                  "resume": True, "backend": "ray", "workers": 2}))
    assert resumed.epochs == 2 and len(resumed.segments) == 1 + 2  # 1 local, then 2 workers
    generations = Counter(Store(first.store).episodes().column("generation").to_pylist())
    assert generations == {1: 6, 2: 6}
    assert float(load_checkpoint(resumed.checkpoint)["policy"]["norm.count"]) == 2 * EPOCH


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "costar_data.rl.cli", *args],
                          capture_output=True, text=True, timeout=300, env=env)


def test_cli_on_a_running_cluster(ray_cluster: LocalRay, tmp_path: Path) -> None:
    run = _cli("--backend", "ray", "--address", ray_cluster.address, "--workers", "2",
               "--algo", "mcrpo", "--envs", "2", "--steps", "400", "--steps-per-epoch", "400",
               "--max-episode-steps", str(EPISODE), "--hidden-sizes", "16", "--update-iters",
               "1", "--store", str(tmp_path / "s"), "--out", str(tmp_path / "r"),
               "--no-progress", env=ray_cluster.env)
    assert run.returncode == 0, run.stderr
    assert "1 epochs, 400 env steps; 2 segments in" in run.stdout
    assert np.isfinite(load_checkpoint(tmp_path / "r" / "checkpoint.pt")["env_steps"])


@pytest.mark.parametrize(("args", "message"), [
    (["--workers", "2"], "workers 2: more than one rollout worker needs --backend ray"),
    (["--backend", "ray", "--workers", "20"], "workers 20: expected at most envs (16)"),
    (["--address", "auto"], "address 'auto': only used with --backend ray"),
])
def test_bad_backend_settings_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           args: list[str], message: str) -> None:
    code = finetune_main(["--algo", "mcrpo", "--store", str(tmp_path / "s"), "--out",
                          str(tmp_path / "r"), *args])
    err = capsys.readouterr().err
    assert code == 1 and message in err and err.count("\n") == 1
    assert not (tmp_path / "s").exists()
