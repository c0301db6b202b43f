"""Trajectory-store benchmark: our MCAP store against Parquet, Minari, HDF5 and raw .npy.

The same synthetic data (random-walk observations with next_obs[t] = obs[t + 1], as in a real
trajectory; 1000-step episodes, 8 tasks taking turns) is written and read back by each format.
Every (format, operation) runs in its own subprocess, formats taking turns round by round, so the
timings of one round are side by side and peak memory is that case's alone. Reads hit a warm page
cache (the files were just written). Results go to ``benchmarks/results/store.md``; a hand-written
``## Notes`` section at its end (the analysis of missed targets) is kept across reruns.

    python benchmarks/store.py                      # 200 episodes (200k transitions), 3 rounds
    python benchmarks/store.py --episodes 40 --rounds 1 --out /tmp/store.md   # quick look
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from costar_data.store import EpisodeData, Store
from costar_data.tasks import suite

FORMATS = ("costar", "minari", "parquet", "hdf5", "npy")
OPERATIONS = ("write", "read_all", "read_task")
FIELDS = ("obs", "action", "reward", "next_obs", "cost", "threshold", "terminated", "truncated")
OBS_DIM, ACT_DIM, STEPS, N_TASKS = 60, 2, 1000, 8


def _tasks() -> list:
    return suite("train", "PointGoal", seed=0, n_tasks=N_TASKS)


def make_data(episodes: int, seed: int = 0) -> list[dict[str, np.ndarray | str]]:
    """Episodes of synthetic transitions, task i % 8 for episode i."""
    rng = np.random.default_rng(seed)
    tasks = _tasks()
    out = []
    for i in range(episodes):
        task = tasks[i % N_TASKS]
        walk = np.cumsum(rng.normal(0, 0.05, (STEPS + 1, OBS_DIM)), axis=0).astype(np.float32)
        truncated = np.zeros(STEPS, bool)
        truncated[-1] = True
        out.append({"task": task.id, "obs": walk[:-1], "next_obs": walk[1:],
                    "action": rng.uniform(-1, 1, (STEPS, ACT_DIM)).astype(np.float32),
                    "reward": rng.normal(size=STEPS).astype(np.float32),
                    "cost": (rng.random(STEPS) < 0.05).astype(np.float32),
                    "threshold": np.full(STEPS, task.threshold, np.float32),
                    "terminated": np.zeros(STEPS, bool), "truncated": truncated})
    return out


def _fsync_tree(path: Path) -> None:
    for p in [path] if path.is_file() else sorted(path.rglob("*")):
        if p.is_file():
            with open(p, "rb+") as f:
                os.fsync(f.fileno())


# --- costar ------------------------------------------------------------------------------------

def costar_write(data: list, path: Path) -> None:
    store = Store(path, create=True)
    episodes = [EpisodeData(task_id=e["task"], policy="random",
                            **{f: e[f] for f in FIELDS}) for e in data]
    with store.writer(_tasks(), policy="random", seed=0) as w:
        for episode in episodes:
            w.write_episode(episode)


def costar_read(path: Path, task: str | None) -> dict[str, np.ndarray]:
    return Store(path).load(task)


# --- parquet -----------------------------------------------------------------------------------

def parquet_write(data: list, path: Path) -> None:
    def column(name: str) -> pa.Array:
        values = np.concatenate([e[name] for e in data])
        if values.ndim == 2:
            return pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), values.shape[1])
        return pa.array(values)

    table = pa.table({"task": pa.array(np.repeat([e["task"] for e in data], STEPS)),
                      "episode": pa.array(np.repeat(np.arange(len(data)), STEPS)),
                      **{f: column(f) for f in FIELDS}})
    pq.write_table(table, path)
    _fsync_tree(path)


def parquet_read(path: Path, task: str | None) -> dict[str, np.ndarray]:
    table = pq.read_table(path, filters=None if task is None else [("task", "=", task)])
    out = {}
    for name in FIELDS:
        col = table.column(name).combine_chunks()
        if name in ("obs", "next_obs", "action"):
            out[name] = col.flatten().to_numpy().reshape(len(col), -1)
        else:
            out[name] = col.to_numpy(zero_copy_only=False)
    return out


# --- hand-read HDF5 (a Minari-like group per episode) -------------------------------------------

_H5_NAMES = {"obs": "observations", "action": "actions", "reward": "rewards",
             "next_obs": "next_observations", "cost": "costs", "threshold": "thresholds",
             "terminated": "terminations", "truncated": "truncations"}


def hdf5_write(data: list, path: Path) -> None:
    with h5py.File(path, "w") as f:
        for i, e in enumerate(data):
            group = f.create_group(f"episode_{i}")
            group.attrs["task_id"] = e["task"]
            group.attrs["total_steps"] = STEPS
            for name, h5name in _H5_NAMES.items():
                group.create_dataset(h5name, data=e[name])
    _fsync_tree(path)


def hdf5_read(path: Path, task: str | None) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        groups = [f[g] for g in f if task is None or f[g].attrs["task_id"] == task]
        total = sum(int(g.attrs["total_steps"]) for g in groups)
        out = {}
        for name, h5name in _H5_NAMES.items():
            first = groups[0][h5name]
            out[name] = np.empty((total, *first.shape[1:]), first.dtype)
            at = 0
            for g in groups:
                ds = g[h5name]
                ds.read_direct(out[name][at:at + ds.shape[0]])
                at += ds.shape[0]
        return out


# --- Minari (its own writer and reader) ---------------------------------------------------------

_MINARI_ID = "bench/store-v0"


def _minari_root(path: Path) -> None:
    os.environ["MINARI_DATASETS_PATH"] = str(path)  # Minari finds datasets by id under it


def minari_write(data: list, path: Path) -> None:
    """``create_dataset_from_buffers`` (default HDF5 storage), with the layout
    ``costar-data export --format minari`` writes: steps + 1 observations, cost / τ / task id in
    infos (entry 0 the reset's), each episode's task id in its metadata."""
    import warnings

    import gymnasium
    import minari
    from minari.data_collector import EpisodeBuffer

    _minari_root(path)
    buffers = [EpisodeBuffer(
        observations=np.concatenate([e["obs"], e["next_obs"][-1:]]), actions=e["action"],
        rewards=e["reward"], terminations=e["terminated"], truncations=e["truncated"],
        infos={"cost": np.concatenate([[0.0], e["cost"]]).astype(np.float32),
               "threshold": np.concatenate([e["threshold"][:1], e["threshold"]]),
               "task_id": [e["task"]] * (STEPS + 1)}) for e in data]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no author, env spec or permalink: a benchmark
        dataset = minari.create_dataset_from_buffers(
            _MINARI_ID, buffers, algorithm_name="random",
            observation_space=gymnasium.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
            action_space=gymnasium.spaces.Box(-1, 1, (ACT_DIM,), np.float32))
    dataset.storage.update_episode_metadata([{"task_id": e["task"]} for e in data])
    _fsync_tree(path)


def minari_read(path: Path, task: str | None) -> dict[str, np.ndarray]:
    """What a Minari user runs: ``load_dataset(id).iterate_episodes()``, arrays concatenated;
    one task's episodes picked by their metadata (Minari has no per-task index)."""
    import minari

    _minari_root(path)
    dataset = minari.load_dataset(_MINARI_ID)
    indices = None
    if task is not None:
        indices = [i for i, m in enumerate(dataset.storage.get_episode_metadata(
            range(dataset.total_episodes))) if m["task_id"] == task]
    parts: dict[str, list[np.ndarray]] = {name: [] for name in FIELDS}
    for ep in dataset.iterate_episodes(indices):
        for name, value in (("obs", ep.observations[:-1]), ("next_obs", ep.observations[1:]),
                            ("action", ep.actions), ("reward", ep.rewards),
                            ("cost", ep.infos["cost"][1:]),
                            ("threshold", ep.infos["threshold"][1:]),
                            ("terminated", ep.terminations), ("truncated", ep.truncations)):
            parts[name].append(value)
    return {name: np.concatenate(values) for name, values in parts.items()}


# --- raw .npy ----------------------------------------------------------------------------------

def npy_write(data: list, path: Path) -> None:
    path.mkdir(parents=True)
    for name in FIELDS:
        np.save(path / f"{name}.npy", np.concatenate([e[name] for e in data]))
    tasks = sorted({e["task"] for e in data})
    np.save(path / "task_index.npy",
            np.repeat([tasks.index(e["task"]) for e in data], STEPS).astype(np.int32))
    (path / "tasks.json").write_text(json.dumps(tasks))
    _fsync_tree(path)


def npy_read(path: Path, task: str | None) -> dict[str, np.ndarray]:
    if task is None:
        return {name: np.load(path / f"{name}.npy") for name in FIELDS}
    index = json.loads((path / "tasks.json").read_text()).index(task)
    rows = np.flatnonzero(np.load(path / "task_index.npy") == index)
    return {name: np.load(path / f"{name}.npy", mmap_mode="r")[rows] for name in FIELDS}


WRITERS = {"costar": costar_write, "minari": minari_write, "parquet": parquet_write,
           "hdf5": hdf5_write, "npy": npy_write}
READERS = {"costar": costar_read, "minari": minari_read, "parquet": parquet_read,
           "hdf5": hdf5_read, "npy": npy_read}
SUFFIX = {"costar": "", "minari": "", "parquet": ".parquet", "hdf5": ".h5", "npy": ""}


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(
        p.stat().st_size for p in path.rglob("*") if p.is_file())


def run_case(fmt: str, op: str, workdir: Path, episodes: int) -> dict[str, float]:
    """One timed operation in this (fresh) process; returns seconds, peak memory, checksum."""
    target = workdir / f"{fmt}{SUFFIX[fmt]}"
    task = _tasks()[3].id
    data = make_data(episodes) if op == "write" else None
    if op == "write":
        shutil.rmtree(target, ignore_errors=True) if target.is_dir() else target.unlink(
            missing_ok=True)
    baseline = _rss()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    start = time.perf_counter()
    if op == "write":
        WRITERS[fmt](data, target)
        result = None
    else:
        result = READERS[fmt](target, None if op == "read_all" else task)
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_SELF)
    cpu = after.ru_utime + after.ru_stime - usage.ru_utime - usage.ru_stime
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - baseline
    out = {"seconds": seconds, "cpu": cpu, "peak_bytes": max(peak, 0), "size": _size(target)}
    if result is not None:
        out["rows"] = len(result["reward"])
        out["checksum"] = float(sum(np.sum(result[f], dtype=np.float64) for f in FIELDS))
        out["bytes"] = int(sum(result[f].nbytes for f in FIELDS))
    return out


def _table(results: dict, episodes: int, rounds: int) -> list[str]:
    n = episodes * STEPS
    med = {k: statistics.median(r["seconds"] for r in v) for k, v in results.items()}
    lines = ["| format | op | transitions | median s (min–max) | CPU s | transitions/s | MB/s | "
             "× npy | costar × this | peak RSS Δ (MiB) | file MB |", "|" + "---|" * 11]
    for op in OPERATIONS:
        for fmt in FORMATS:
            runs = results[(fmt, op)]
            rows = runs[0].get("rows", n)
            seconds = med[(fmt, op)]
            mb = runs[0].get("bytes", n * (2 * OBS_DIM + ACT_DIM + 3) * 4 + 2 * n) / 1e6
            times = [r["seconds"] for r in runs]
            lines.append(
                f"| {fmt} | {op} | {rows:,} | {seconds:.3f} ({min(times):.3f}–{max(times):.3f})"
                f" | {statistics.median(r['cpu'] for r in runs):.3f} | {rows / seconds:,.0f}"
                f" | {mb / seconds:,.0f} | "
                f"{med[('npy', op)] / seconds:.2f} | {seconds / med[('costar', op)]:.2f} | "
                f"{max(r['peak_bytes'] for r in runs) / 2**20:.0f} | "
                f"{runs[-1]['size'] / 1e6:.1f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=200,
                        help="1000-step episodes (default 200 = 200k transitions)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds; medians over them")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/costar-store-bench"),
                        help="scratch directory (deleted first)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/store.md"),
                        help="markdown results file")
    parser.add_argument("--case", nargs=2, metavar=("FORMAT", "OP"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(run_case(*args.case, args.workdir, args.episodes)))
        return
    shutil.rmtree(args.workdir, ignore_errors=True)
    args.workdir.mkdir(parents=True)
    load_before = os.getloadavg()[0]
    results: dict[tuple[str, str], list[dict]] = {}
    for _ in range(args.rounds):
        for op in OPERATIONS:
            for fmt in FORMATS:
                done = subprocess.run(
                    [sys.executable, __file__, "--case", fmt, op, "--workdir", str(args.workdir),
                     "--episodes", str(args.episodes)], capture_output=True, text=True, check=True)
                results.setdefault((fmt, op), []).append(json.loads(done.stdout))
    checks = {(f, op): results[(f, op)][0]["checksum"] for f in FORMATS for op in OPERATIONS[1:]}
    for op in OPERATIONS[1:]:
        values = {checks[(f, op)] for f in FORMATS}
        assert len(values) == 1, f"formats disagree on {op}: {checks}"
    med = {k: statistics.median(r["seconds"] for r in v) for k, v in results.items()}
    n = args.episodes * STEPS
    targets = [
        ("read all ≥ 0.5 × npy", med[("npy", "read_all")] / med[("costar", "read_all")], 0.5),
        ("read all ≥ 5 × Parquet", med[("parquet", "read_all")] / med[("costar", "read_all")], 5),
        ("read all ≥ 5 × HDF5", med[("hdf5", "read_all")] / med[("costar", "read_all")], 5),
        ("write ≥ 500k transitions/s", n / med[("costar", "write")] / 1e3, 500),
        ("one task of 8 ≤ 0.25 × read all",
         med[("costar", "read_task")] / med[("costar", "read_all")], 0.25),
    ]
    lines = [
        "# Trajectory store benchmark", "",
        f"Command: `python benchmarks/store.py --episodes {args.episodes} --rounds {args.rounds}`"
        "  ",
        f"Run: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; 1-min load average {load_before:.2f} "
        f"before, {os.getloadavg()[0]:.2f} after (2 cores shared with other work)  ",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Linux {platform.release()}; Python {platform.python_version()}, numpy {np.__version__}",
        "",
        f"Data: {args.episodes} episodes × {STEPS} steps = {n:,} transitions, obs {OBS_DIM}, "
        f"act {ACT_DIM}, {N_TASKS} tasks taking turns; obs a random walk with next_obs[t] = "
        "obs[t+1]. Each (format, op) runs in its own subprocess, formats taking turns in each "
        "round; times are wall-clock medians over rounds (min–max), CPU s the median process CPU "
        "time (all threads) of the operation, peak RSS Δ is the most the process grew "
        "during the operation. Reads come from a warm page cache. Every format's reads return "
        "the same checksum. `× npy` is npy time / this time; `costar × this` is this time / "
        "costar time (how many times faster costar is).", "",
        "Formats: **costar** = `Store.writer` / `Store.load` (MCAP, zstd chunk per episode, "
        "CRC-checked on read); **minari** = Minari's own API, what its users run: "
        "`minari.create_dataset_from_buffers` (default HDF5 storage; the layout "
        "`costar-data export --format minari` writes) and `minari.load_dataset(id)"
        ".iterate_episodes()` with the arrays concatenated, one task's episodes chosen by their "
        "episode metadata; **parquet** = pyarrow `write_table` defaults (snappy), one row per "
        "transition, vectors as fixed-size lists, task read with `filters=`; **hdf5** = h5py, "
        "a Minari-like group per episode, uncompressed, `read_direct` into preallocated arrays "
        "(a hand-optimised reader, not Minari's); "
        "**npy** = one `.npy` per field, task read by row mask on an mmap. Writes include fsync.",
        "", *_table(results, args.episodes, args.rounds), "", "## Targets", "",
        "| target | measured | met |", "|---|---|---|",
        *[f"| {name} | {value:.2f}{'k/s' if 'write' in name else '×'} | "
          f"{'yes' if (value <= bound if '≤' in name else value >= bound) else 'no'} |"
          for name, value, bound in targets],
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    notes = args.out.read_text().partition("\n## Notes")[2] if args.out.exists() else ""
    args.out.write_text("\n".join(lines) + "\n" + ("\n## Notes" + notes if notes else ""))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
