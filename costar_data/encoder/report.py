"""What a pretraining run leaves besides the checkpoint: metrics CSV and two PNGs.

Figures are drawn without pyplot, so importing the encoder never changes a user's backend.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from costar_data.encoder.evaluate import EvalResult

# Columns of metrics.csv; held-out columns are empty on steps without an evaluation.
COLUMNS = ("step", "elapsed_s", "lr", "loss", "mi_bound", "batch_accuracy",
           "heldout_accuracy", "heldout_loss", "heldout_mi_bound", "heldout_label_accuracy",
           "heldout_label_mi_bound")


def write_metrics(path: Path, history: Sequence[dict[str, float]]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS, restval="")
        writer.writeheader()
        writer.writerows(history)


def _column(history: Sequence[dict[str, float]], key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [row for row in history if key in row]
    return np.array([row["step"] for row in rows]), np.array([row[key] for row in rows])


def plot_curves(path: Path, history: Sequence[dict[str, float]], log_n: float,
                final: EvalResult) -> None:
    """Loss, MI bound (against log N) and held-out accuracy (against chance) over steps."""
    fig = Figure(figsize=(13, 3.6))
    axes = fig.subplots(1, 3)
    steps, loss = _column(history, "loss")
    axes[0].plot(steps, loss, lw=0.8, label="train")
    axes[0].plot(*_column(history, "heldout_loss"), "o-", ms=3, label="held-out")
    axes[0].set(title="InfoNCE loss", xlabel="step")
    axes[1].plot(*_column(history, "mi_bound"), lw=0.8, label="train (log N − loss)")
    axes[1].plot(*_column(history, "heldout_mi_bound"), "o-", ms=3, label="held-out")
    axes[1].axhline(log_n, color="k", ls="--", lw=0.8, label=f"log N = {log_n:.2f}")
    axes[1].set(title="MI lower bound (nats)", xlabel="step")
    axes[2].plot(*_column(history, "heldout_accuracy"), "o-", ms=3, label="held-out")
    axes[2].axhline(final.chance, color="k", ls="--", lw=0.8, label=f"chance {final.chance:.2f}")
    axes[2].set(title="task identification accuracy", xlabel="step", ylim=(0, 1.02))
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")


def _constraint_and_tau(task_id: str) -> tuple[str, float]:
    """``"PointGoal:A>B@500:tau=24.5"`` → ``("PointGoal:A>B@500", 24.5)``."""
    constraint, _, tau = task_id.rpartition(":tau=")
    return constraint, float(tau)


def plot_projection(path: Path, final: EvalResult, task_ids: Sequence[str]) -> None:
    """Held-out z projected on its first two principal components.

    Colour is τ on a continuous scale (τ is ordered, so a colour bar reads better than one
    legend entry per task); marker shape is the constraint (env and cost schedule), and the
    legend names only those.
    """
    z = final.z - final.z.mean(axis=0)
    _, singular, components = np.linalg.svd(z, full_matrices=False)
    xy = np.zeros((len(z), 2))
    xy[:, :min(2, len(components))] = z @ components[:2].T
    share = np.zeros(2)
    share[:min(2, len(singular))] = singular[:2] ** 2 / max(float((singular ** 2).sum()), 1e-12)
    parsed = [_constraint_and_tau(t) for t in task_ids]
    constraints = list(dict.fromkeys(c for c, _ in parsed))
    envs = {c.split(":")[0] for c in constraints}
    taus = np.array([tau for _, tau in parsed])
    norm = Normalize(taus.min(), taus.max() if taus.max() > taus.min() else taus.min() + 1)
    cmap = colormaps["viridis"]
    fig = Figure(figsize=(7.5, 5.5))
    ax = fig.subplots()
    for index, (constraint, tau) in enumerate(parsed):
        chosen = final.task == index
        marker = _MARKERS[constraints.index(constraint) % len(_MARKERS)]
        ax.scatter(xy[chosen, 0], xy[chosen, 1], s=16, alpha=0.75, marker=marker,
                   color=cmap(norm(tau)), linewidths=0)
    for number, constraint in enumerate(constraints):
        ax.scatter([], [], marker=_MARKERS[number % len(_MARKERS)], color="0.35", s=20,
                   label=constraint.split(":", 1)[1] if len(envs) == 1 else constraint)
    ax.legend(title="schedule" if len(envs) == 1 else "env:schedule", fontsize=8,
              title_fontsize=8, loc="best")
    if taus.max() > taus.min():
        bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax)
        bar.set_label("threshold τ")
    env_note = f"{next(iter(envs))}, " if len(envs) == 1 else ""
    ax.set(title=f"held-out z, PCA: {env_note}{len(task_ids)} tasks "
                 f"(accuracy {final.accuracy:.2f}, chance {final.chance:.2f})",
           xlabel=f"PC1 ({share[0]:.0%})", ylabel=f"PC2 ({share[1]:.0%})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
