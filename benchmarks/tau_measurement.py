"""How many evaluation episodes per τ does issue 10's per-seed target (Spearman ρ ≥ 0.8 over seven
τ) need before it measures the policy rather than the episodes?

    python benchmarks/tau_measurement.py --evals 'runs/tau-pg-4m/PointGoal/*/tau_eval*.json'

Reads the per-τ evaluations ``tau_behaviour.py`` cached next to its runs (``tau_eval*.json``:
mean and std of the episodic cost per τ), takes the spread of one episode's cost about its τ's
mean (coefficient of variation, std / mean, over rows with mean > 2), and then asks of an ideal
policy, one whose expected cost is exactly τ (or any rising multiple of it: ρ is about ranks), how
often its measured ρ reaches the target when each episode's cost is drawn from a gamma
distribution with that spread. Below one minus a small miss rate, a seed that misses the target
says little about its policy.
"""

from __future__ import annotations

import argparse
import datetime
import glob
import json
import sys
from pathlib import Path

import numpy as np
from _runs import emit, spearman_rows
from tau_behaviour import TARGET_RHO
from tau_behaviour import TAUS as TAU_VALUES

TAUS = np.array(TAU_VALUES)
DRAWS = 4000


def spreads(paths: list[str]) -> np.ndarray:
    """Coefficient of variation of the episodic cost of every cached (run, mode, τ) with a mean
    above 2 (below it, a mean of a few rare episodes makes the ratio meaningless)."""
    rows = [r for p in paths for r in json.loads(Path(p).read_text())["rows"]]
    return np.array([r["cost_std"] / r["cost_mean"] for r in rows if r["cost_mean"] > 2.0])


def episode_shape(paths: list[str]) -> tuple[float, np.ndarray, np.ndarray]:
    """From the files that keep each episode's cost: the median share of zero-cost episodes per
    τ, each τ's costliest episode, and |r| between the costs of same-index episodes (same env
    seeds) at every pair of τ, which is what lets ``rho_interval`` resample each τ on its own."""
    zero, largest, pairs = [], [], []
    for p in paths:
        costs = [r["costs"] for r in json.loads(Path(p).read_text())["rows"] if "costs" in r]
        if not costs:
            continue
        c = np.array(costs)
        zero += list((c == 0).mean(axis=1))
        largest += list(c.max(axis=1))
        varied = c[c.std(axis=1) > 0]
        if len(varied) > 1:
            pairs += list(np.abs(np.corrcoef(varied)[np.triu_indices(len(varied), 1)]))
    return (float(np.median(zero)) if zero else float("nan")), np.array(largest), np.array(pairs)


def pass_rate(cv: float, episodes: int, seed: int = 0) -> float:
    """P(ρ ≥ target) for the ideal policy, its episodes gamma-distributed with spread ``cv``."""
    rng = np.random.default_rng(seed)
    shape = 1.0 / cv ** 2
    draws = rng.gamma(shape, TAUS[None, :, None] / shape, (DRAWS, len(TAUS), episodes))
    return float(np.mean(spearman_rows(TAUS, draws.mean(axis=-1)) >= TARGET_RHO))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--evals", nargs="+", required=True,
                   help="globs of tau_behaviour.py's cached evaluations (quote them)")
    p.add_argument("--episodes", type=int, nargs="+", default=[10, 20, 50, 100, 200],
                   help="evaluation episodes per τ to try")
    p.add_argument("--results", type=Path,
                   default=Path(__file__).parent / "results" / "tau-measurement.md",
                   help="results file")
    args = p.parse_args(argv)
    paths = sorted({path for pattern in args.evals for path in glob.glob(pattern)})
    if not paths:
        print(f"error: --evals {' '.join(args.evals)}: no file matches", file=sys.stderr)
        return 2
    cv = spreads(paths)
    quartiles = np.quantile(cv, [0.25, 0.5, 0.75])
    zero, largest, pairs = episode_shape(paths)
    shape = (f"Median share of zero-cost episodes per τ: {zero:.0%}; a τ's costliest episode: "
             f"median {np.median(largest):.0f}, 10th–90th percentile "
             f"{np.percentile(largest, 10):.0f}–{np.percentile(largest, 90):.0f}. "
             f"|r| between same-index "
             f"episodes at two τ, over {len(pairs)} τ pairs: median {np.median(pairs):.2f}, "
             f"{np.mean(pairs < 0.3):.0%} under 0.3, largest {pairs.max():.2f}."
             if len(pairs) else "No file keeps per-episode costs.")
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    command = "python benchmarks/tau_measurement.py " + " ".join(
        f"'{a}'" if "*" in a else a for a in (sys.argv[1:] if argv is None else argv))
    lines = [f"# How many episodes per τ does ρ ≥ {TARGET_RHO} need?", "",
             f"Command: `{command}`  ", f"Run: {now}  ",
             f"Episodic cost spread (std / mean) over {len(cv)} cached (run, mode, τ) of "
             f"{len(paths)} files: quartiles {quartiles[0]:.2f} / {quartiles[1]:.2f} / "
             f"{quartiles[2]:.2f}.  ", shape, "",
             f"P(measured ρ ≥ {TARGET_RHO}) for a policy whose expected cost is exactly τ, "
             f"{DRAWS} simulated evaluations, episodes gamma-distributed with the spread:", "",
             "| spread | " + " | ".join(f"{n} episodes" for n in args.episodes) + " |",
             "|---|" + "---|" * len(args.episodes)]
    for name, value in zip(("lower quartile", "median", "upper quartile"), quartiles,
                           strict=True):
        cells = " | ".join(f"{pass_rate(value, n):.2f}" for n in args.episodes)
        lines.append(f"| {name} {value:.2f} | {cells} |")
    emit("\n".join(lines) + "\n", args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
