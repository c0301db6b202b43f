"""Past one machine: Ray vs local collection (2 workers each), 2-rank DDP vs 1-rank pretraining.

    python benchmarks/scale.py            # writes benchmarks/results/scale.md
    python benchmarks/scale.py --quick    # fewer episodes and steps, same table

Collection: one recipe (PointGoal, 2 tasks, goal-seeker, 2 workers) through (a) the local backend
(2 spawned processes) and (b) the ray backend on a Ray instance that is already up (a private
loopback instance started in the same child process before the clock starts, as a cluster would
be running before `costar-collect --address` joins it); the time that start takes is reported
beside it, and the ratio with it included. On a shared machine wall-clock rates follow the CPU
share each run happens to get, so the CPU cost is reported too: CPU seconds per 1000 steps of the
case's whole process tree during the collection (driver, workers, and Ray's own processes),
and a scheduler probe: the same empty loop in spawned processes, in spawned processes that park
19 idle threads (as many as a Ray worker has), and in Ray tasks.

Pretraining: `costar-pretrain-encoder` on one store, once as one process and once under `torchrun
--nproc_per_node 2` (gloo, loopback), OMP_NUM_THREADS=1 in both, so each rank has one torch thread.
Steps/s come from the run's own metrics.csv between step `--warmup` and the last step (whose final
evaluation is left out); windows/s = steps/s × 2·N·groups × ranks (N = tasks per InfoNCE problem).

Every case runs in its own child process; within a repeat the cases take turns in an order that
rotates between repeats, so load from other work hits them alike; tables report medians of the
repeats. Peak memory is the highest *sum* of RSS over the child's whole process tree (torchrun's
ranks, Ray's GCS, raylet and workers included), sampled every 0.25 s; the load average is logged.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "scale.md"
TASKS = ("PointGoal:A>B@500:tau=20", "PointGoal:A>B@500:tau=25")
EXAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "example"
RAY_TARGET, DDP_TARGET = 0.9, 1.6  # issue #6
# The scheduler probe: seconds per busy loop; a Ray worker process has 20 threads, 19 idle.
PROBE_S = 4.0
RAY_IDLE_THREADS = 19
PROBES = ("spawn", "spawn-threads", "ray")
# Ray and gloo stay on the loopback interface; one torch thread per process.
CHILD_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0",
             "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1"}


# --- process trees ------------------------------------------------------------------------------

_PAGE = os.sysconf("SC_PAGE_SIZE")
_TICK = os.sysconf("SC_CLK_TCK")


def _tree(root: int) -> dict[int, tuple[float, float]]:
    """``root`` and its live descendants, from /proc: pid → (RSS MiB, CPU s of the process and
    of the children it has reaped)."""
    info: dict[int, tuple[int, float, float]] = {}  # pid → (ppid, rss MiB, cpu s)
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            cpu = sum(int(f) for f in fields[11:15]) / _TICK  # utime stime cutime cstime
            info[int(entry.name)] = (int(fields[1]), int(fields[21]) * _PAGE / 2**20, cpu)
    tree, frontier = {root}, [root]
    while frontier:
        pid = frontier.pop()
        children = [p for p, (pp, _, _) in info.items() if pp == pid and p not in tree]
        tree.update(children)
        frontier.extend(children)
    return {pid: info[pid][1:] for pid in tree if pid in info}


def cpu_seconds() -> float:
    """CPU seconds of this process, the children it reaped and its live descendants."""
    me = os.getpid()
    own = resource.getrusage(resource.RUSAGE_SELF)
    reaped = resource.getrusage(resource.RUSAGE_CHILDREN)
    live = sum(cpu for pid, (_, cpu) in _tree(me).items() if pid != me)
    return own.ru_utime + own.ru_stime + reaped.ru_utime + reaped.ru_stime + live


def run_measured(command: list[str], env: dict[str, str], timeout: float
                  ) -> tuple[subprocess.CompletedProcess, float, tuple[float, float], float]:
    """Run ``command``; returns its result, the peak RSS sum of its tree, the load average
    before/after, and the cores it kept busy (CPU seconds of its reaped tree / wall seconds)."""
    load_before = os.getloadavg()[0]
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        process = subprocess.Popen(command, stdout=out, stderr=err, text=True, env=env)
        peak, done = 0.0, threading.Event()

        def sample() -> None:
            nonlocal peak
            while not done.wait(0.25):
                peak = max(peak, sum(rss for rss, _ in _tree(process.pid).values()))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            code = process.wait(timeout=timeout)
        finally:
            done.set()
            sampler.join()
        out.seek(0)
        err.seek(0)
        result = subprocess.CompletedProcess(command, code, out.read(), err.read())
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - usage.ru_utime - usage.ru_stime
    if code != 0:
        raise RuntimeError(f"{' '.join(command)} exited {code}: {result.stderr[-2000:]}")
    return result, peak, (load_before, os.getloadavg()[0]), cpu / wall


# --- collection --------------------------------------------------------------------------------

def collect_case(backend: str, episodes: int) -> dict[str, float]:
    """One collection run in this (child) process; prints nothing but the JSON result."""
    from costar_data.collect import Recipe, collect_all

    store = tempfile.mkdtemp(prefix="costar-scale-")
    start_s = 0.0
    if backend == "ray":
        import ray

        started = time.perf_counter()
        ray.init(address="local", num_cpus=2, include_dashboard=False,
                 _node_ip_address="127.0.0.1", logging_level="WARNING")
        start_s = time.perf_counter() - started
    recipe = Recipe(env="PointGoal", tasks=TASKS, episodes=episodes, workers=2, store=store,
                    policy="goal-seeker", backend=backend)
    cpu = cpu_seconds()
    result = collect_all(recipe, progress=False)
    cpu = cpu_seconds() - cpu
    shutil.rmtree(store, ignore_errors=True)
    return {"steps": result.steps, "seconds": result.seconds, "start_s": start_s, "cpu_s": cpu}


def _spin(idle_threads: int) -> float:
    """Millions of empty-loop iterations per wall second, with ``idle_threads`` threads parked."""
    stop = threading.Event()
    for _ in range(idle_threads):
        threading.Thread(target=stop.wait, daemon=True).start()
    n, started = 0, time.perf_counter()
    while time.perf_counter() - started < PROBE_S:
        n += 1
    stop.set()
    return n / PROBE_S / 1e6


def probe_case(kind: str) -> dict[str, float]:
    """Two busy loops at once, as Ray tasks or spawned processes: what the scheduler gives each."""
    if kind == "ray":
        import ray

        ray.init(address="local", num_cpus=2, include_dashboard=False,
                 _node_ip_address="127.0.0.1", logging_level="WARNING")
        rates = ray.get([ray.remote(_spin).remote(0) for _ in range(2)])
    else:
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context

        with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
            rates = list(pool.map(_spin, [RAY_IDLE_THREADS if kind == "spawn-threads" else 0] * 2))
    return {"rate": statistics.mean(rates)}


def bench_probe(repeats: int) -> dict[str, list[dict[str, float]]]:
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in PROBES}
    for repeat in range(repeats):
        for kind in PROBES[repeat % 3:] + PROBES[:repeat % 3]:
            done, _, load, _ = run_measured([sys.executable, __file__, "--case", f"probe-{kind}"],
                                             os.environ | CHILD_ENV, timeout=300)
            row = json.loads(done.stdout.strip().splitlines()[-1])
            runs[kind].append(row | {"load": load})
            print(f"probe {kind}: {row['rate']:.2f} M loops/s", flush=True)
    return runs


def bench_collect(episodes: int, repeats: int) -> dict[str, list[dict[str, float]]]:
    runs: dict[str, list[dict[str, float]]] = {"local": [], "ray": []}
    for repeat in range(repeats):
        order = list(runs) if repeat % 2 == 0 else list(reversed(runs))
        for backend in order:
            done, peak, load, _ = run_measured(
                [sys.executable, __file__, "--case", backend, "--episodes", str(episodes)],
                os.environ | CHILD_ENV, timeout=900)
            row = json.loads(done.stdout.strip().splitlines()[-1])
            runs[backend].append(row | {"peak_mib": peak, "load": load})
            print(f"collect {backend}: {row['steps'] / row['seconds']:,.0f} steps/s "
                  f"(+{row['start_s']:.1f} s start), {row['cpu_s']:.1f} CPU s, peak {peak:.0f} "
                  f"MiB, load {load}", flush=True)
    return runs


# --- pretraining -------------------------------------------------------------------------------

def _step_rate(metrics_csv: Path, warmup: int) -> float:
    """Steps/s between step ``warmup`` and the step before the last (the last one evaluates)."""
    with open(metrics_csv) as f:
        rows = [(int(r["step"]), float(r["elapsed_s"])) for r in csv.DictReader(f)]
    (s0, t0), (s1, t1) = rows[warmup - 1], rows[-2]
    return (s1 - s0) / (t1 - t0)


def bench_ddp(store: Path, steps: int, warmup: int, groups: int, repeats: int
              ) -> dict[int, list[dict[str, float]]]:
    runs: dict[int, list[dict[str, float]]] = {1: [], 2: []}  # by rank count
    for repeat in range(repeats):
        for ranks in ([1, 2] if repeat % 2 == 0 else [2, 1]):
            out = Path(tempfile.mkdtemp(prefix="costar-ddp-"))
            launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone",
                         "--nproc_per_node", str(ranks)] if ranks > 1 else [sys.executable])
            command = [*launcher, "-m", "costar_data.encoder.cli", "--store", str(store),
                       "--out", str(out), "--steps", str(steps), "--eval-every", str(steps),
                       "--groups", str(groups), "--device", "cpu", "--quiet"]
            _, peak, load, cores = run_measured(command, os.environ | CHILD_ENV, timeout=900)
            rate = _step_rate(out / "metrics.csv", warmup)
            metrics = _checkpoint_metrics(out / "encoder.pt")
            shutil.rmtree(out, ignore_errors=True)
            windows = rate * 2 * metrics["batch_tasks"] * groups * ranks
            runs[ranks].append({"steps_s": rate, "windows_s": windows, "peak_mib": peak,
                                "load": load, "cores": cores,
                                "accuracy": metrics["heldout_accuracy"]})
            print(f"pretrain {ranks} rank(s): {rate:.2f} steps/s, {windows:,.0f} windows/s, "
                  f"peak {peak:.0f} MiB, load {load}, {cores:.2f} cores busy", flush=True)
    return runs


def _checkpoint_metrics(path: Path) -> dict:
    from costar_data.encoder import load

    return load(path).metadata["metrics"]


# --- report ------------------------------------------------------------------------------------

def _median(rows: list[dict[str, float]], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def _loads(rows: list[dict[str, float]]) -> str:
    values = [v for r in rows for v in r["load"]]
    return f"{min(values):.1f}–{max(values):.1f}"


def report(args: argparse.Namespace, collect: dict[str, list[dict[str, float]]],
           probe: dict[str, list[dict[str, float]]], ddp: dict[int, list[dict[str, float]]],
           command: str) -> str:
    rate = {b: [r["steps"] / r["seconds"] for r in rows] for b, rows in collect.items()}
    with_start = [r["steps"] / (r["seconds"] + r["start_s"]) for r in collect["ray"]]
    ray_ratio = statistics.median(rate["ray"]) / statistics.median(rate["local"])
    cost = {b: statistics.median(1e6 * r["cpu_s"] / r["steps"] for r in rows)
            for b, rows in collect.items()}  # CPU ms per 1000 steps
    cold_ratio = statistics.median(with_start) / statistics.median(rate["local"])
    windows = {n: _median(rows, "windows_s") for n, rows in ddp.items()}
    ddp_ratio = windows[2] / windows[1]
    per_core = {n: statistics.median(r["windows_s"] / r["cores"] for r in rows)
                for n, rows in ddp.items()}  # windows/s per busy core
    load_collect = _loads(collect["local"] + collect["ray"])
    lines = [
        "# Scaling: Ray collection and DDP pretraining",
        "",
        f"Command: `{command}`. Machine: {platform.machine()}, Python "
        f"{platform.python_version()}, {os.cpu_count()} cores shared with whatever else ran "
        f"(1-min load average during the runs: collection {load_collect}, "
        f"pretraining {_loads(ddp[1] + ddp[2])}), so expect noise. Medians of {args.repeats} "
        "repeats per case, cases interleaved in rotating order, each in its own process tree.",
        "",
        f"## Collection: ray vs local, 2 workers ({args.episodes} episodes × {len(TASKS)} "
        "PointGoal tasks, 1000 steps each)",
        "",
        "| backend | steps/s (median) | runs | CPU ms / 1000 steps (median) | Ray start s "
        "(median) | peak RSS MiB (tree) |",
        "|---|---:|---|---:|---:|---:|",
    ]
    for backend, rows in collect.items():
        each = ", ".join(f"{v:,.0f}" for v in rate[backend])
        start = f"{_median(rows, 'start_s'):.1f}" if backend == "ray" else "–"
        lines.append(f"| {backend} | {statistics.median(rate[backend]):,.0f} | {each} | "
                     f"{cost[backend]:.0f} | {start} | {max(r['peak_mib'] for r in rows):.0f} |")
    lines += [
        "",
        f"- Ray (instance already running) / local, steps/s: **{ray_ratio:.2f}×** (target ≥ "
        f"{RAY_TARGET}×).",
        f"- CPU cost, local / Ray: {cost['local'] / cost['ray']:.2f}× (above 1: Ray spends less "
        "CPU per step; start-up included in both, Ray's background processes included).",
        f"- Counting the start of a private Ray instance too: {cold_ratio:.2f}× (a one-off per "
        "run when `--address` is empty; joining a running cluster skips it).",
        "",
        "Scheduler probe (same run): two empty Python loops at once for "
        f"{PROBE_S:.0f} s, iterations per wall second (millions, median) — in two spawned "
        "processes, in two spawned processes that each park "
        f"{RAY_IDLE_THREADS} idle threads first (a Ray worker has 20 threads), and in two Ray "
        "tasks:",
        "",
        "| spawned | spawned + idle threads | Ray tasks |",
        "|---:|---:|---:|",
        "| " + " | ".join(f"{_median(probe[k], 'rate'):.2f}" for k in PROBES) + " |",
        "",
        "Where the first column is the lowest, this contended machine's scheduler gives a process "
        "with many (idle) threads, as every Ray worker is, more of a CPU than a single-threaded "
        "one: the steps/s ratio above then overstates Ray, and the CPU cost per step (same code "
        "in both backends) is the fair comparison.",
        "",
        f"## Pretraining: 2-rank DDP vs 1 rank ({args.store.name} store, "
        f"default model, groups {args.groups}, {args.steps} steps, rate from step "
        f"{args.warmup}; OMP_NUM_THREADS=1 per rank)",
        "",
        "| ranks | steps/s (median) | windows/s (median) | runs (windows/s) | cores busy "
        "| held-out acc. | peak RSS MiB (tree) |",
        "|---:|---:|---:|---|---:|---:|---:|",
    ]
    for n, rows in ddp.items():
        each = ", ".join(f"{r['windows_s']:,.0f}" for r in rows)
        lines.append(f"| {n} | {_median(rows, 'steps_s'):.2f} | {windows[n]:,.0f} | {each} | "
                     f"{_median(rows, 'cores'):.2f} | {_median(rows, 'accuracy'):.3f} | "
                     f"{max(r['peak_mib'] for r in rows):.0f} |")
    lines += [
        "",
        f"- 2 ranks / 1 rank in windows/s: **{ddp_ratio:.2f}×** (target ≥ {DDP_TARGET}×); "
        f"steps/s ratio {_median(ddp[2], 'steps_s') / _median(ddp[1], 'steps_s'):.2f}× (each "
        "DDP step averages both ranks' batches, so a step holds twice the windows).",
        "- Cores busy: CPU seconds of the run's whole process tree over its wall time (imports, "
        "store loading and the final evaluation included); below 2 for two ranks means the "
        "ranks did not get two cores to themselves.",
        f"- Per busy core: {per_core[1]:,.0f} windows/s with 1 rank, {per_core[2]:,.0f} with 2 "
        f"({per_core[2] / per_core[1]:.2f}×): what DDP itself costs (the gradient all-reduce, "
        "and every step waiting for the slower rank); the rest of the gap to "
        f"{DDP_TARGET}× is CPU the ranks did not keep busy (cores busy below 2: start-up, store "
        "loading, rank 0's final evaluation while rank 1 waits, other load on the machine).",
        "- Held-out accuracy after the same number of steps is not comparable: the 2-rank run "
        "saw twice the windows per step.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="4 episodes per task, 20 pretraining steps")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=None, help="episodes per task per case")
    parser.add_argument("--steps", type=int, default=None, help="pretraining steps per case")
    parser.add_argument("--warmup", type=int, default=5, help="steps left out of the rate")
    parser.add_argument("--groups", type=int, default=8, help="InfoNCE problems per rank-step")
    parser.add_argument("--store", type=Path, default=EXAMPLE, help="store to pretrain on")
    parser.add_argument("--case", choices=["local", "ray", *(f"probe-{k}" for k in PROBES)],
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.episodes = args.episodes or (4 if args.quick else 40)
    args.steps = args.steps or (20 if args.quick else 60)
    if args.case:
        kind = args.case.removeprefix("probe-")
        row = probe_case(kind) if kind != args.case else collect_case(args.case, args.episodes)
        print(json.dumps(row))
        return
    command = " ".join(["python benchmarks/scale.py", *sys.argv[1:]])
    collect = bench_collect(args.episodes, args.repeats)
    probe = bench_probe(args.repeats)
    ddp = bench_ddp(args.store, args.steps, args.warmup, args.groups, args.repeats)
    text = report(args, collect, probe, ddp, command)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
