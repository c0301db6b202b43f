"""Encoder finetuning in the online loop: what it costs per epoch to see the store's new data.

    python benchmarks/finetune_sampler.py            # writes benchmarks/results/finetune-sampler.md
    python benchmarks/finetune_sampler.py --quick    # a smaller store

A PointGoal store of ``--episodes`` episodes per train-suite task (random policy) stands for the
offline data plus the online epochs so far; then, per repeat, one more 20-episode segment (an
epoch of 20k env steps) is added and the window sampler is brought up to date twice, side by
side: (a) rebuilt from the whole store, as finetuning did before (``store_sampler``), and (b)
extended with the new segment only, as ``EncoderFinetuner`` does now. Medians of the repeats.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "finetune-sampler.md"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 episodes per task, 2 repeats")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per task (8 tasks)")
    parser.add_argument("--repeats", type=int, default=None)
    args = parser.parse_args()
    episodes = args.episodes or (10 if args.quick else 60)
    repeats = args.repeats or (2 if args.quick else 5)

    import torch

    from costar_data.collect import Recipe, collect_all
    from costar_data.encoder import EncoderConfig, SafeTaskEncoder, save_checkpoint, store_sampler
    from costar_data.encoder import load as load_encoder
    from costar_data.rl.finetune import EncoderFinetuner
    from costar_data.store import Store

    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="costar-finetune-sampler-"))
    base = {"env": "PointGoal", "suite": "train", "store": str(work / "store"), "policy": "random"}
    collect_all(Recipe(**base, episodes=episodes), progress=False)
    save_checkpoint(work / "encoder.pt", SafeTaskEncoder(EncoderConfig(), 44, 2))
    encoder = load_encoder(work / "encoder.pt")
    store = Store(work / "store")
    finetuner = EncoderFinetuner(encoder, store, steps=0, lr=1e-4, groups=1, seed=0)
    finetuner.epoch(0)  # the first epoch builds the sampler from the whole store, as before
    rebuild, extend, sizes = [], [], []
    for repeat in range(repeats):
        collect_all(Recipe(**base, episodes=3, seed=100 + repeat), progress=False)
        t0 = time.perf_counter()
        store_sampler(Store(work / "store"), encoder.config.window, 0.0, repeat,
                      normaliser=encoder.normaliser)
        t1 = time.perf_counter()
        finetuner.epoch(repeat + 1)
        t2 = time.perf_counter()
        rebuild.append(t1 - t0)
        extend.append(t2 - t1)
        sizes.append(int(Store(work / "store").episodes().column("steps").to_numpy().sum()))
        print(f"{sizes[-1]:,} transitions: rebuild {rebuild[-1]:.2f} s, extend "
              f"{extend[-1]:.3f} s", flush=True)
    shutil.rmtree(work, ignore_errors=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    command = " ".join(["python benchmarks/finetune_sampler.py", *sys.argv[1:]])
    text = "\n".join([
        "# Encoder finetuning: bringing the window sampler up to date each epoch",
        "",
        f"Command: `{command}`. Machine: {platform.machine()}, Python "
        f"{platform.python_version()}, {os.cpu_count()} cores, one torch thread; 1-min load "
        f"average {os.getloadavg()[0]:.2f} at the end. Store: {sizes[0]:,}–{sizes[-1]:,} "
        f"PointGoal transitions (8 tasks); each repeat adds a segment of 24 episodes (24k "
        f"transitions, about one online epoch) and then times both paths. Medians of {repeats}.",
        "",
        "| path | seconds per epoch (median) | runs |",
        "|---|---:|---|",
        f"| rebuild from the whole store (before) | {statistics.median(rebuild):.2f} | "
        + ", ".join(f"{v:.2f}" for v in rebuild) + " |",
        f"| extend with the new segment (now) | {statistics.median(extend):.3f} | "
        + ", ".join(f"{v:.3f}" for v in extend) + " |",
        "",
        f"- Extend / rebuild: **{statistics.median(extend) / statistics.median(rebuild):.3f}×** "
        "the time. A rebuild reads and decompresses every segment and re-tokenises every "
        "transition, so it grows with the store; the extension reads one segment and re-sorts "
        "the pool index (a merge of a few sorted runs).",
        f"- Peak RSS of the benchmark process: {peak:,.0f} MiB (the rebuild holds a second copy "
        "of the tokens while it runs).",
    ]) + "\n"
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
