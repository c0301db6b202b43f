"""The online loop's rollouts on Ray: ``costar-finetune --backend ray --workers 2`` vs local.

    python benchmarks/scale_loop.py            # writes benchmarks/results/scale-loop.md
    python benchmarks/scale_loop.py --quick    # 2 short epochs, one repeat (smoke check)

Each case trains PointGoal through ``costar_data.rl.loop.train`` for ``--epochs`` epochs of
20,000 env steps, in a fresh child process: ``costar`` (CRPO on (s, z), frozen default encoder,
randomly initialised, which costs what a trained one costs) and ``mcrpo`` (CRPO on (s, τ)),
each (a) locally, 16 envs in the learner's process, and on a Ray instance that is already up (a
private loopback instance started in the child before the clock, as a cluster would be running)
with 2 rollout actors, (b) ``split``: the same 16 envs, 8 per actor, and (c) ``grown``: 16 envs
per actor (32 in all; the epoch still holds 20,000 steps). Most of a rollout step's cost is per
call (one policy and one encoder call for all of a worker's envs), so (b) shows what halving
each worker's batch costs and (c) what adding workers with envs gives. One torch thread per
process everywhere. The rate is env-steps/s of the epochs after the first (the first pays the
actors' start-up and imports; reported beside it). The learner's time splits into waiting for
the rollout and the CRPO update (which stays serial on the learner). Cores busy: CPU seconds of
the child's whole process tree during ``train`` over its wall time. Peak memory is the
highest sum of RSS over the child's process tree (Ray's GCS, raylet and actors included).
Cases take turns in an order that rotates between repeats; tables report medians.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from scale import CHILD_ENV, cpu_seconds, run_measured

RESULTS = Path(__file__).parent / "results" / "scale-loop.md"
# algo-backend, and for ray: "split" (the local run's 16 envs over the workers) or "grown"
# (16 envs per worker, as one would add envs with workers on a cluster).
CASES = ("costar-local", "costar-ray-split", "costar-ray-grown",
         "mcrpo-local", "mcrpo-ray-split", "mcrpo-ray-grown")
EPOCH_STEPS, ENVS, WORKERS = 20_000, 16, 2


def loop_case(case: str, epochs: int) -> dict:
    """One training run in this (child) process; prints nothing but the JSON result."""
    import torch

    from costar_data.encoder import EncoderConfig, SafeTaskEncoder, save_checkpoint
    from costar_data.rl.config import RLConfig
    from costar_data.rl.loop import LoopConfig, train

    algo, backend, *layout = case.split("-")
    envs = ENVS * WORKERS if layout == ["grown"] else ENVS
    work = Path(tempfile.mkdtemp(prefix="costar-scale-loop-"))
    start_s = 0.0
    if backend == "ray":
        import ray

        started = time.perf_counter()
        ray.init(address="local", num_cpus=WORKERS, include_dashboard=False,
                 _node_ip_address="127.0.0.1", logging_level="WARNING")
        start_s = time.perf_counter() - started
    torch.manual_seed(0)
    save_checkpoint(work / "encoder.pt", SafeTaskEncoder(EncoderConfig(), 44, 2))
    cfg = LoopConfig(store=str(work / "store"), out=str(work / "run"), algo=algo,
                     encoder=str(work / "encoder.pt"), env="PointGoal",
                     steps=epochs * EPOCH_STEPS, envs=envs, progress=False, backend=backend,
                     workers=WORKERS if backend == "ray" else 1,
                     rl=RLConfig(steps_per_epoch=EPOCH_STEPS))
    cpu, started = cpu_seconds(), time.perf_counter()
    result = train(cfg)
    wall = time.perf_counter() - started
    cpu = cpu_seconds() - cpu  # Ray's actors, GCS and raylet included
    with open(work / "run" / "progress.csv") as f:
        rates = [float(r["charts/steps_per_s"]) for r in csv.DictReader(f)]
    return {"rates": rates, "wall": wall, "start_s": start_s, "env_steps": result.env_steps,
            "rollout_s": result.timings["rollout"], "update_s": result.timings["update"],
            "cores": cpu / wall}


def bench(epochs: int, repeats: int) -> dict[str, list[dict]]:
    runs: dict[str, list[dict]] = {case: [] for case in CASES}
    for repeat in range(repeats):
        shift = repeat % len(CASES)
        for case in CASES[shift:] + CASES[:shift]:
            done, peak, load, _ = run_measured(
                [sys.executable, __file__, "--case", case, "--epochs", str(epochs)],
                os.environ | CHILD_ENV, timeout=1800)
            row = json.loads(done.stdout.strip().splitlines()[-1])
            runs[case].append(row | {"peak_mib": peak, "load": load})
            later = statistics.median(row["rates"][1:] or row["rates"])
            print(f"{case}: {later:,.0f} env-steps/s after epoch 1 (epoch 1 "
                  f"{row['rates'][0]:,.0f}), peak {peak:.0f} MiB, load {load}, "
                  f"{row['cores']:.2f} cores busy", flush=True)
    return runs


def _later_rate(row: dict) -> float:
    return statistics.median(row["rates"][1:] or row["rates"])


def report(args: argparse.Namespace, runs: dict[str, list[dict]], command: str) -> str:
    rate = {case: statistics.median(_later_rate(r) for r in rows) for case, rows in runs.items()}
    loads = [v for rows in runs.values() for r in rows for v in r["load"]]
    lines = [
        "# Scaling the online loop: rollouts on Ray (2 workers) vs local",
        "",
        f"Command: `{command}`. Machine: {platform.machine()}, Python "
        f"{platform.python_version()}, {os.cpu_count()} cores (1-min load average during the "
        f"runs {min(loads):.1f}–{max(loads):.1f}). PointGoal, {args.epochs} epochs of "
        f"{EPOCH_STEPS:,} env steps per run; local: {ENVS} envs; ray-split: {ENVS} envs over "
        f"{WORKERS} actors; ray-grown: {ENVS} envs per actor. Medians of {args.repeats} "
        "repeats; rates from the epochs after the first.",
        "",
        "| case | env-steps/s (median) | runs | epoch 1 env-steps/s | learner: rollout wait / "
        "update s per epoch | cores busy | peak RSS MiB (tree) |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for case, rows in runs.items():
        each = ", ".join(f"{_later_rate(r):,.0f}" for r in rows)
        first = statistics.median(r["rates"][0] for r in rows)
        wait = statistics.median(r["rollout_s"] / len(r["rates"]) for r in rows)
        update = statistics.median(r["update_s"] / len(r["rates"]) for r in rows)
        cores = statistics.median(r["cores"] for r in rows)
        lines.append(f"| {case} | {rate[case]:,.0f} | {each} | {first:,.0f} | {wait:.1f} / "
                     f"{update:.1f} | {cores:.2f} | {max(r['peak_mib'] for r in rows):.0f} |")
    start = statistics.median(r["start_s"] for case, rows in runs.items() if "ray" in case
                              for r in rows)
    lines += [
        "",
        "- Ray 2 workers / local, env-steps/s: COSTAR split "
        f"**{rate['costar-ray-split'] / rate['costar-local']:.2f}×**, grown "
        f"**{rate['costar-ray-grown'] / rate['costar-local']:.2f}×**; MCRPO split "
        f"**{rate['mcrpo-ray-split'] / rate['mcrpo-local']:.2f}×**, grown "
        f"**{rate['mcrpo-ray-grown'] / rate['mcrpo-local']:.2f}×**.",
        f"- Starting the private Ray instance took {start:.1f} s (median), outside the rates "
        "(a cluster that is already running skips it; `costar-finetune` without `--address` "
        "pays it once per run).",
        "- Where the time goes: the update stays on the learner, serial (CRPO's critic passes, "
        "~2.5–3 s per 20k-step epoch here), and a rollout step costs mostly per call, not per "
        "env (one policy and one encoder call for all of a worker's envs). Splitting the same "
        "envs over 2 workers therefore shortens the rollout wait little; giving each worker as "
        "many envs as the local run has is where workers pay: COSTAR's rollout (encoder-bound) "
        "gains most, MCRPO's (already shorter than its update) least. More workers on more "
        "cores shrink the rollout wait further; the update then bounds an epoch.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 epochs, 1 repeat")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--epochs", type=int, default=None, help="epochs per run")
    parser.add_argument("--case", choices=CASES, help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.epochs = args.epochs or (2 if args.quick else 4)
    args.repeats = args.repeats or (1 if args.quick else 3)
    if args.case:
        print(json.dumps(loop_case(args.case, args.epochs)))
        return
    command = " ".join(["python benchmarks/scale_loop.py", *sys.argv[1:]])
    text = report(args, bench(args.epochs, args.repeats), command)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
