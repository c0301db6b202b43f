"""Helpers the benchmark drivers share: running the CLIs, reading run dirs, the offline encoder.

They read only what a ``costar-finetune`` run leaves on disk (``checkpoint.pt``,
``progress.csv``), so a driver does not depend on where the RL modules live.
"""

from __future__ import annotations

import csv
import resource
import shlex
import signal
import subprocess
from pathlib import Path

import numpy as np

from costar_data.tasks import TRAIN_TAU_RANGE, suite

# Sauté's reward on the budget input, with -0.05 for each overspent step (LoopConfig settings):
# tau_behaviour.py's mcrpo-saute-* methods and study.py --saute
SAUTE_NEG = {"threshold_input": "budget", "reward_shaping": "saute", "unsafe_reward": -0.05}

CHECKPOINT = "checkpoint.pt"  # costar-finetune's run files
PROGRESS = "progress.csv"


def children_cpu() -> float:
    """CPU seconds (user + system) of every child process this one has waited for."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_cli(cmd: list[str], quiet: bool = False) -> float:
    """Run one console-script command, echoed first so a log shows what ran; returns the CPU
    seconds it used (its own children included).

    The command stops with the driver. A SIGTERM to the driver is passed on to it, so no
    orphaned ``costar-finetune`` keeps its run directory locked. On Ctrl-C (which the terminal
    sends to both) the driver waits for it to stop on its own. ``subprocess.run`` would
    SIGKILL it 0.25 s later, mid-checkpoint if that is where it was."""
    print("$ " + shlex.join(cmd), flush=True)
    before = children_cpu()
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL if quiet else None)
    previous = signal.signal(signal.SIGTERM, lambda *_: child.terminate())
    try:
        code = child.wait()
    except KeyboardInterrupt:
        child.wait()
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    if code:
        raise subprocess.CalledProcessError(code, cmd)
    return children_cpu() - before


def progress(run: Path) -> dict[str, np.ndarray]:
    """``progress.csv`` of a run as float columns (empty cells are NaN); {} when absent."""
    path = run / PROGRESS
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {key: np.array([float(r[key]) if r.get(key) else np.nan for r in rows])
            for key in rows[0]}


def finished(run: Path, steps: int) -> bool:
    """The run has a checkpoint and its log reached ``steps`` env steps."""
    log = progress(run)
    return (run / CHECKPOINT).exists() and bool(log) and log["env_steps"][-1] >= steps


def suite_taus(name: str, env: str) -> str:
    """A training suite's τ in words, for the reports: ``8 τ ~ U[20, 30]`` for ``train`` (drawn
    per seed), the thresholds themselves for a fixed suite."""
    tasks = suite(name, env)
    if name == "train":
        return "{} τ ~ U[{:g}, {:g}]".format(len(tasks), *TRAIN_TAU_RANGE)
    return "τ " + ", ".join(f"{t.threshold:g}" for t in tasks)


def pretrained_encoder(store: Path, out: Path, collections: list[list[str]],
                       pretrain: tuple[str, ...] = ()) -> Path:
    """``out/encoder.pt``, pretrained on ``store`` after collecting it (each entry of
    ``collections`` is one ``costar-collect`` flag list); skipped when it is already there."""
    if (out / "encoder.pt").exists():
        print(f"{out / 'encoder.pt'}: there, offline store and pretraining skipped")
    else:
        for flags in collections:
            run_cli(["costar-collect", *flags, "--store", str(store), "--quiet"])
        run_cli(["costar-pretrain-encoder", "--store", str(store), "--out", str(out),
                 "--quiet", *pretrain])
    return out / "encoder.pt"


def hand_written(path: Path) -> str:
    """A results file's notes from its first '## … (written by hand' heading on, so that
    regenerating the tables above keeps them."""
    lines = (path.read_text() if path.exists() else "").splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines)
                  if line.startswith("## ") and "(written by hand" in line), None)
    return "" if start is None else "\n" + "".join(lines[start:])


def save_figure(fig, path: Path, dpi: int) -> None:
    """Save a results plot beside its results file (the folder made if missing, as ``emit``
    does for the text, which is written after it) and close the figure."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def emit(text: str, results: Path | None) -> None:
    """Write ``text`` to the results file (its folder made if missing), keeping its hand-written
    notes, or print it."""
    if results is None:
        print(text)
    else:
        results.parent.mkdir(parents=True, exist_ok=True)
        results.write_text(text + hand_written(results))
        print(f"wrote {results}")


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (average ranks for ties; NaN if either side is constant)."""
    return float(spearman_rows(np.asarray(x, np.float64), np.asarray(y, np.float64)[None])[0])


BOOTSTRAP = 2000  # resamples behind ρ's interval
INTERVAL = (5.0, 95.0)  # percentiles of the resampled ρ: a 90 % interval


def rho_interval(tau: np.ndarray, costs: list[list[float]], seed: int = 0) -> tuple[float, float]:
    """A 90 % bootstrap interval of Spearman ρ(τ, mean cost): the episodes of each τ resampled
    with replacement, independently per τ (same-index episodes of two τ are nearly uncorrelated).
    Episodic cost is heavy-tailed (std ≈ 1.4 × mean on PointGoal, results/tau-measurement.md), so
    with 10 episodes per τ the standard error of a mean is about the τ spacing; the interval says
    whether a seed's ρ is a measurement at all."""
    rng = np.random.default_rng(seed)
    means = np.stack([rng.choice(np.asarray(c), (BOOTSTRAP, len(c))).mean(axis=1)
                      for c in costs], axis=1)
    rhos = spearman_rows(np.asarray(tau, np.float64), means)
    if np.isnan(rhos).all():  # no cost anywhere: ρ is undefined, as spearman says
        return float("nan"), float("nan")
    low, high = np.nanpercentile(rhos, INTERVAL)
    return float(low), float(high)


def spearman_rows(x: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """``spearman(x, y)`` for each row ``y`` of ``ys`` at once (average ranks for ties)."""
    def ranks(v: np.ndarray) -> np.ndarray:  # rows of v: count below + half the ties
        below = (v[..., None, :] < v[..., :, None]).sum(-1)
        tied = (v[..., None, :] == v[..., :, None]).sum(-1)
        return below + (tied - 1) / 2.0
    rx, ry = ranks(x)[None, :], ranks(ys)
    rx, ry = rx - rx.mean(-1, keepdims=True), ry - ry.mean(-1, keepdims=True)
    norm = np.sqrt((rx ** 2).sum(-1) * (ry ** 2).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, (rx * ry).sum(-1) / norm, np.nan)
