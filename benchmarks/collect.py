"""Collection throughput: costar-collect vs a bare loop that stores nothing; 1 vs 2 workers.

    python benchmarks/collect.py            # full run, writes benchmarks/results/collect.md
    python benchmarks/collect.py --quick    # fewer episodes, same table

Every case runs in its own subprocess (so peak RSS is per case), cases interleave within each
repeat so machine noise hits them alike, and the table reports medians of the repeats.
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
import tempfile
import time
from pathlib import Path

import gymnasium
import numpy as np

RESULTS = Path(__file__).parent / "results" / "collect.md"
TASKS = ("PointGoal:A>B@500:tau=20", "PointGoal:A>B@500:tau=25")


def _bare(episodes: int) -> int:
    """The same env and policy stepping, nothing buffered or stored."""
    import costar_data.envs  # noqa: F401
    from costar_data.collect.policies import make_policy
    from costar_data.collect.worker import episode_seed
    from costar_data.tasks import TaskSpec

    env = gymnasium.make("costar/PointGoal-v0")
    policy = make_policy("goal-seeker", env, "PointGoal")
    steps = 0
    for e in range(episodes):
        for t, task in enumerate(TASKS):
            seed = episode_seed(0, t, e)
            obs, _ = env.reset(seed=seed, options={"task": TaskSpec.from_id(task)})
            policy.reset(np.random.default_rng(seed))
            done = False
            while not done:
                obs, _, term, trunc, _ = env.step(policy.act(obs))
                done = term or trunc
                steps += 1
    return steps


def _collect(episodes: int, workers: int, store: str) -> int:
    from costar_data.collect import Recipe, collect_all

    recipe = Recipe(env="PointGoal", tasks=TASKS, episodes=episodes, workers=workers,
                    store=store, policy="goal-seeker")
    return collect_all(recipe, progress=False).steps


def run_case(case: str, episodes: int) -> dict[str, float]:
    """One measurement in this process: steps, seconds, peak RSS (MiB, this process + children)."""
    import costar_data.collect  # noqa: F401  (imports are not what is measured)

    store = tempfile.mkdtemp(prefix="costar-bench-")
    cpu_start = _cpu_seconds()
    start = time.perf_counter()
    if case == "bare":
        steps = _bare(episodes)
    else:
        steps = _collect(episodes, int(case.removeprefix("collect-w")), store)
    seconds = time.perf_counter() - start
    cpu = _cpu_seconds() - cpu_start
    shutil.rmtree(store, ignore_errors=True)
    peak = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
               resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024
    return {"steps": steps, "seconds": seconds, "cores": cpu / seconds, "peak_mib": peak}


def _cpu_seconds() -> float:
    """User + system CPU of this process and its reaped children (the spawned workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 episodes per task instead of 40")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--case", help=argparse.SUPPRESS)
    parser.add_argument("--episodes", type=int, default=None, help="episodes per task per case")
    args = parser.parse_args()
    episodes = args.episodes or (4 if args.quick else 40)
    if args.case:
        print(json.dumps(run_case(args.case, episodes)))
        return
    cases = ("bare", "collect-w1", "collect-w2")
    runs: dict[str, list[dict[str, float]]] = {c: [] for c in cases}
    load_before = os.getloadavg()[0]
    for _ in range(args.repeats):
        for case in cases:
            out = subprocess.run([sys.executable, __file__, "--case", case, "--episodes",
                                  str(episodes)], capture_output=True, text=True, check=True)
            runs[case].append(json.loads(out.stdout.strip().splitlines()[-1]))
    load_after = os.getloadavg()[0]
    rate = {c: statistics.median(r["steps"] / r["seconds"] for r in runs[c]) for c in cases}
    peak = {c: max(r["peak_mib"] for r in runs[c]) for c in cases}
    overhead = 1 - rate["collect-w1"] / rate["bare"]
    scaling = rate["collect-w2"] / rate["collect-w1"]
    command = "python benchmarks/collect.py" + (" --quick" if args.quick else "")
    lines = [
        "# Collection throughput",
        "",
        f"Command: `{command}` — {episodes} episodes × {len(TASKS)} PointGoal tasks "
        f"(1000 steps each) per case, goal-seeker policy, median of {args.repeats} interleaved "
        f"repeats, each case in its own process. Machine: {platform.machine()}, "
        f"Python {platform.python_version()}, 2 cores shared with other work; 1-min load average "
        f"{load_before:.2f} before, {load_after:.2f} after.",
        "",
        "| case | steps/s (median) | runs | cores busy (median) | peak RSS MiB |",
        "|---|---:|---|---:|---:|",
    ]
    for case in cases:
        each = ", ".join(f"{r['steps'] / r['seconds']:,.0f}" for r in runs[case])
        cores = statistics.median(r["cores"] for r in runs[case])
        lines.append(f"| {case} | {rate[case]:,.0f} | {each} | {cores:.2f} | {peak[case]:.0f} |")
    lines += [
        "",
        f"- Store overhead of `costar-collect` (1 worker) over the bare loop: **{overhead:.1%}** "
        "(target ≤ 10 %).",
        f"- 2 workers vs 1: **{scaling:.2f}×** (target ≥ 1.7×). Peak RSS of the 2-worker case "
        "is the largest single process (parent or a worker). `cores busy` is CPU seconds (the "
        "process and its workers) per wall second: where the 2-worker case gets far less than 2 "
        "cores, the machine's other load, not the collector, bounds the scaling.",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
