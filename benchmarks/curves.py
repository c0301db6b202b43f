"""Training curves of runs side by side, up to the same epoch.

    python benchmarks/curves.py --runs runs/a runs/b --epochs 138 \
        --results benchmarks/results/curves-….md

For a run stopped early (or runs of different lengths): each run's progress.csv up to
``--epochs`` epochs, in quarters (mean return / cost / τ / tasks over τ + η, as
``tau_behaviour.py`` reports them, and the share of episodes over τ), and a plot of return
and cost against env steps beside the table (the same name, .png). The return is the env's,
whatever reward the update used.
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from _runs import emit, progress, save_figure
from tau_behaviour import quarters

SMOOTH = 5  # epochs in the plot's moving mean


def _smooth(y: np.ndarray) -> np.ndarray:
    return np.convolve(y, np.ones(SMOOTH) / SMOOTH, mode="valid")


def plot(logs: dict[Path, dict[str, np.ndarray]], epochs: int, path: Path) -> None:
    """Return and cost against env steps, one line per run."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for run, log in logs.items():
        steps = log["env_steps"][:epochs][SMOOTH - 1:]
        for ax, key in zip(axes, ("charts/ep_return", "charts/ep_cost"), strict=True):
            ax.plot(steps, _smooth(log[key][:epochs]), label=str(run), lw=1)
    for ax, name in zip(axes, ("episode return (env's reward)", "episode cost"), strict=True):
        ax.set_xlabel("env steps")
        ax.set_title(f"{name}, moving mean of {SMOOTH} epochs")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--runs", nargs="+", type=Path, required=True, help="run directories")
    p.add_argument("--epochs", type=int, required=True,
                   help="epochs of each run to compare (the shortest run's, for a fair view)")
    p.add_argument("--results", type=Path, required=True, help="results file (markdown)")
    args = p.parse_args(argv)
    logs = {run: progress(run) for run in args.runs}
    for run, log in logs.items():
        rows = len(log.get("epoch", []))
        if rows < args.epochs:
            p.error(f"{run / 'progress.csv'}: {rows} epochs, expected at least {args.epochs}")
    image = args.results.with_suffix(".png")
    plot(logs, args.epochs, image)
    steps = logs[args.runs[0]]["env_steps"][args.epochs - 1]
    lines = ["# Training curves side by side", "",
             f"Command: `python benchmarks/curves.py {' '.join(sys.argv[1:])}`  ",
             f"Run: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; the first "
             f"{args.epochs} epochs of each run ({steps:,.0f} env steps), progress.csv: "
             "sampled actions on the training tasks.", "",
             "Per quarter of those epochs: mean return / cost / τ / tasks over τ + η / share "
             "of episodes over τ.", "",
             "| run | Q1 | Q2 | Q3 | Q4 |", "|---|---|---|---|---|"]
    for run, log in logs.items():
        cells = [f"{q['return']:.2f} / {q['cost']:.1f} / {q['tau']:.1f} / {q['violating']:.1f} / "
                 f"{q['violation']:.2f}" for q in quarters(log, args.epochs)]
        lines.append(f"| {run} | " + " | ".join(cells) + " |")
    lines += ["", f"![return and cost]({image.name})"]
    emit("\n".join(lines) + "\n", args.results)
    print(f"wrote {image}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
