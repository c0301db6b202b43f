"""Policy-update cost of CUP (MCUP) and CRPO, against an earlier commit, side by side.

    python benchmarks/update.py --base c3bd56f          # writes benchmarks/results/update.md

Each repeat runs one ``update`` of a PointGoal-sized epoch (20,000 samples, obs 44 + τ, act 2,
default ``RLConfig``: CUP 40 passes of minibatch 64 per stage with its KL early stops, CRPO one
natural-gradient step and 10 critic passes of 128) in a fresh subprocess, for the current tree
and for ``--base`` checked out in a temporary git worktree, taking turns so load from other
processes hits both alike. Reported: median seconds per update and per CUP minibatch step
(update seconds / (PPO + projection passes × minibatches); the early stops may end the stages
after different numbers of passes), and each child's peak RSS.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _runs import emit

ROOT = Path(__file__).resolve().parent.parent
CHILD = Path(__file__).resolve().parent / "_update_child.py"
RESULTS = ROOT / "benchmarks" / "results" / "update.md"
SAMPLES = 20_000


def _run(tree: Path, algo: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(CHILD), algo, str(SAMPLES)], env=env,
                         capture_output=True, text=True, check=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", default="c3bd56f", help="git ref to compare against")
    p.add_argument("--repeats", type=int, default=3, help="updates per variant and algorithm")
    args = p.parse_args()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "-f", "--detach", str(base), args.base],
                       cwd=ROOT, check=True, capture_output=True)
        try:
            runs: dict[tuple[str, str], list[dict]] = {}
            for _ in range(args.repeats):
                for algo in ("mcup", "mcrpo"):
                    for name, tree in (("base", base), ("current", ROOT)):
                        runs.setdefault((algo, name), []).append(_run(tree, algo))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT,
                           check=False, capture_output=True)
    minibatches = -(-SAMPLES // 64)
    lines = [
        "# Policy-update cost: CUP (MCUP) and CRPO, current tree vs an earlier commit", "",
        f"Command: `python benchmarks/update.py --base {args.base} --repeats {args.repeats}`  ",
        f"Run: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; {platform.machine()}, "
        f"{os.cpu_count()} cores (shared), Python {platform.python_version()}, 1 torch thread; "
        f"1-min load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after  ",
        f"One update of {SAMPLES:,} samples (PointGoal sizes, default RLConfig), fresh "
        f"subprocess per run, base and current taking turns; medians of {args.repeats}.", "",
        "| algo | tree | s per update | CUP passes (PPO + projection) | ms per CUP minibatch "
        "step | peak RSS MiB |", "|---|---|---|---|---|---|",
    ]
    medians = {}
    for (algo, name), rows in runs.items():
        s = statistics.median(r["s"] for r in rows)
        medians[(algo, name)] = s
        passes = ""
        per_step = ""
        if algo == "mcup":
            counts = [r["ppo_iters"] + r["proj_iters"] for r in rows]
            passes = f"{statistics.median(counts):.0f}"
            steps = [r["s"] / c / minibatches * 1e3 for r, c in zip(rows, counts, strict=True)]
            per_step = f"{statistics.median(steps):.3f}"
        rss = statistics.median(r["rss_mb"] for r in rows)
        lines.append(f"| {algo} | {name} | {s:.2f} | {passes} | {per_step} | {rss:.0f} |")
    lines.append("")
    for algo in ("mcup", "mcrpo"):
        ratios = [c["s"] / b["s"] for b, c in zip(runs[(algo, "base")], runs[(algo, "current")],
                                                   strict=True)]
        lines.append(f"- {algo}: current / base time per update = "
                     f"{medians[(algo, 'current')] / medians[(algo, 'base')]:.2f} (ratio of the "
                     f"medians); per repeat, side by side: median {statistics.median(ratios):.2f}"
                     f" ({min(ratios):.2f}–{max(ratios):.2f})")
    emit("\n".join(lines) + "\n", RESULTS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
