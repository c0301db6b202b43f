"""``costar-eval``'s outputs: JSON, CSV, a Table-1-style markdown table and PNG plots.

Episodes of runs of the same method (different seeds) are pooled per task, so a cell reads
"return mean ± std / cost mean ± std over all their episodes", as the COSTAR paper's Table 1
reports over 20 episodes, next to the violation rate (share of episodes with cost > τ), which a
mean below τ can hide. Training curves come from each run's ``progress.csv`` (mean ± std over
the method's runs, with the τ its episodes had); the OOD-threshold plot shows, at each evaluated
τ only, the mean episodic cost ± its standard error against the cost = τ line, the violation
rate and the return.

Figures are drawn without pyplot, so importing this module never changes a user's backend.
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter, PercentFormatter

from costar_data.rl.evaluation.evaluate import TaskResult
from costar_data.rl.run.log import CSV_NAME

Row = dict[str, float | str | int]

TABLE_LEGEND = (
    "return / cost: mean ± standard deviation over the episodes of all of a method's runs "
    "pooled ({episodes}); ✗: the mean episodic cost is above the task's τ. violations: share "
    "of those episodes whose cost exceeded τ (violating / evaluated), which a mean below τ can "
    "hide."
)


def pooled(results: list[TaskResult]) -> list[Row]:
    """One row per (method, task): episodes of all the method's runs together."""
    groups: dict[tuple[str, str], list[TaskResult]] = defaultdict(list)
    for r in results:
        groups[(r.method, r.task_id)].append(r)
    rows = []
    for (method, task), group in groups.items():
        merged = TaskResult(method, ",".join(r.run for r in group), task, group[0].threshold,
                            [x for r in group for x in r.returns],
                            [x for r in group for x in r.costs])
        rows.append(merged.row() | {"runs": len(group)})
    return rows


def _episodes_note(rows: list[Row]) -> str:
    counts = sorted({int(r["episodes"]) for r in rows})
    span = str(counts[0]) if len(counts) == 1 else f"{counts[0]}–{counts[-1]}"
    return f"{span} episodes per cell"


def markdown_table(rows: list[Row]) -> str:
    """Tasks × methods, return / cost and violation rate, then a legend of the symbols."""
    methods = sorted({str(r["method"]) for r in rows})
    tasks = list(dict.fromkeys(str(r["task"]) for r in rows))
    cell = {(str(r["task"]), str(r["method"])): r for r in rows}
    header = [h for m in methods for h in (f"{m} return / cost", f"{m} violations")]
    lines = ["| task | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
    for task in tasks:
        cells = []
        for m in methods:
            r = cell.get((task, m))
            if r is None:
                cells += ["–", "–"]
                continue
            flag = " ✗" if float(r["cost_mean"]) > float(r["threshold"]) else ""
            cells.append(f"{float(r['return_mean']):.2f} ± {float(r['return_std']):.2f} / "
                         f"{float(r['cost_mean']):.1f} ± {float(r['cost_std']):.1f}{flag}")
            n = int(r["episodes"])
            violating = round(float(r["violation_rate"]) * n)
            cells.append(f"{float(r['violation_rate']):.0%} ({violating}/{n})")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n" + TABLE_LEGEND.format(episodes=_episodes_note(rows)) + "\n"


def _curves(run_dir: Path) -> dict[str, np.ndarray]:
    with (run_dir / CSV_NAME).open(newline="") as f:
        rows = list(csv.DictReader(f))
    def column(name: str) -> np.ndarray:
        return np.array([float(r[name]) if r.get(name) not in (None, "") else np.nan
                         for r in rows])
    return {"steps": column("env_steps"), "return": column("charts/ep_return"),
            "cost": column("charts/ep_cost"), "threshold": column("charts/threshold"),
            "eval_return": column("eval/return"), "eval_cost": column("eval/cost")}


def _mean_std(ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over runs (axis 0); NaN where no run has a value yet."""
    seen = np.isfinite(ys).any(0)  # epochs before the first finished episode are NaN
    mean = np.full(ys.shape[1], np.nan)
    std = np.full(ys.shape[1], np.nan)
    mean[seen], std[seen] = np.nanmean(ys[:, seen], 0), np.nanstd(ys[:, seen], 0)
    return mean, std


def _eval_points(curve: dict[str, np.ndarray], key: str) -> tuple[np.ndarray, np.ndarray]:
    """The epochs that have an evaluation-curve point: (env steps, values)."""
    seen = np.isfinite(curve[key])
    return curve["steps"][seen], curve[key][seen]


def training_figure(runs: dict[str, list[Path]]) -> Figure:
    """Return and cost vs env steps per method, mean ± std over its runs; τ in the cost panel.

    Top row: the training rollouts (stochastic policy, every task the suite draws). Bottom row,
    when the runs logged one: the evaluation curve (deterministic policy, fixed test tasks)."""
    loaded = {m: [_curves(d) for d in dirs if (d / CSV_NAME).exists()]
              for m, dirs in sorted(runs.items())}
    with_eval = any(np.isfinite(c["eval_return"]).any() for cs in loaded.values() for c in cs)
    fig = Figure(figsize=(10, 7.2 if with_eval else 3.9))
    axes = np.atleast_2d(fig.subplots(2 if with_eval else 1, 2))
    n_runs = 0
    for index, (method, curves) in enumerate(loaded.items()):
        if not curves:
            continue
        n_runs += len(curves)
        colour = f"C{index}"
        label = f"{method} ({len(curves)} run{'s' * (len(curves) > 1)})"
        grid = min((c["steps"] for c in curves), key=lambda s: s[-1] if len(s) else 0)
        marker = "o" if len(grid) <= 20 else None  # a run of a few epochs still shows points
        for ax, key in zip(axes[0], ("return", "cost"), strict=True):
            mean, std = _mean_std(np.stack([np.interp(grid, c["steps"], c[key])
                                            for c in curves]))
            low = np.maximum(mean - std, 0) if key == "cost" else mean - std
            ax.plot(grid, mean, color=colour, marker=marker, ms=3, label=label)
            ax.fill_between(grid, low, mean + std, color=colour, alpha=0.2, lw=0)
        tau, _ = _mean_std(np.stack([np.interp(grid, c["steps"], c["threshold"])
                                     for c in curves]))
        if np.isfinite(tau).any():
            axes[0, 1].plot(grid, tau, color=colour, ls="--", lw=1, marker=marker, ms=2)
        if with_eval:
            for ax, key in zip(axes[1], ("eval_return", "eval_cost"), strict=True):
                points = [_eval_points(c, key) for c in curves if np.isfinite(c[key]).any()]
                if not points:
                    continue
                steps = min((p[0] for p in points), key=len)
                mean, std = _mean_std(np.stack([np.interp(steps, *p) for p in points]))
                low = np.maximum(mean - std, 0) if key == "eval_cost" else mean - std
                ax.plot(steps, mean, color=colour, marker="o", ms=3, label=label)
                ax.fill_between(steps, low, mean + std, color=colour, alpha=0.2, lw=0)
    axes[0, 1].plot([], [], color="0.3", ls="--", lw=1, label="τ of those episodes, per method")
    for ax in axes.flat:
        ax.xaxis.set_major_formatter(EngFormatter())
    for ax in axes[:, 1]:
        ax.set_ylim(bottom=0)
    axes[0, 0].set_title("training rollouts: episodic return")
    axes[0, 1].set_title("training rollouts: episodic cost (dashed: τ)")
    if with_eval:
        axes[1, 0].set_title("evaluation (deterministic, fixed test tasks): return")
        axes[1, 1].set_title("evaluation: episodic cost (test τ in [20, 30])")
        _label(axes[1], "env steps", ("return", "cost"))
    rows = ("top: training rollouts, mean over each method's recent episodes per epoch; bottom: "
            "evaluation curve; " if with_eval else "Training: mean over each method's recent "
            "episodes per epoch; ")
    fig.suptitle(f"{rows}band ±1 std over its runs ({n_runs} run{'s' * (n_runs != 1)})",
                 fontsize=10)
    _label(axes[0], "env steps", ("return", "cost"))
    axes[0, 1].legend(fontsize=7)
    return fig


def plot_training(runs: dict[str, list[Path]], path: Path) -> Path:
    """Write :func:`training_figure` to ``path``."""
    return _save(training_figure(runs), path)


def _sem(values: list[float]) -> float:
    """Standard error of the mean (0 for a single episode)."""
    return float(np.std(values, ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


def threshold_figure(results: list[TaskResult], suite: str) -> Figure:
    """At each evaluated τ: mean cost ± SE (with cost = τ), violation rate, mean return ± SE.

    Points are markers only (nothing joins τ values that were not evaluated); methods are nudged
    apart on the τ axis so their bars do not overlap; cost bars stop at 0, the least cost there is.
    """
    groups: dict[str, dict[float, list[TaskResult]]] = defaultdict(lambda: defaultdict(list))
    for r in results:
        groups[r.method][float(r.threshold)].append(r)
    taus = sorted({float(r.threshold) for r in results})
    span = (taus[-1] - taus[0]) or 1.0
    methods = sorted(groups)
    fig = Figure(figsize=(13, 4))
    axes = fig.subplots(1, 3)
    counts = set()
    for index, method in enumerate(methods):
        offset = (index - (len(methods) - 1) / 2) * 0.012 * span
        x, cost, cost_se, rate, ret, ret_se = [], [], [], [], [], []
        for tau, group in sorted(groups[method].items()):
            costs = [c for r in group for c in r.costs]
            returns = [x for r in group for x in r.returns]
            counts.add(len(costs))
            x.append(tau + offset)
            cost.append(float(np.mean(costs)))
            cost_se.append(_sem(costs))
            rate.append(float(np.mean(np.asarray(costs) > tau)))
            ret.append(float(np.mean(returns)))
            ret_se.append(_sem(returns))
        cost_arr, se_arr = np.asarray(cost), np.asarray(cost_se)
        below = np.minimum(se_arr, cost_arr)  # clip the bar at cost 0
        style = {"color": f"C{index}", "marker": "o", "ls": "none", "capsize": 3, "ms": 5}
        axes[0].errorbar(x, cost, yerr=[below, se_arr], label=method, **style)
        axes[1].plot(x, rate, color=f"C{index}", marker="o", ls="none", ms=6, label=method)
        axes[2].errorbar(x, ret, yerr=ret_se, label=method, **style)
    axes[0].plot(taus, taus, "k--", lw=0.8, label="cost = τ")
    axes[0].set_ylim(bottom=-0.03 * axes[0].get_ylim()[1])  # room for markers at cost 0
    axes[1].set_ylim(-0.03, 1.03)
    axes[1].yaxis.set_major_formatter(PercentFormatter(1.0))
    for ax in axes:
        ax.set_xticks(taus)
    axes[0].set_title("episodic cost, mean ± SE")
    axes[1].set_title("violation rate (cost > τ)")
    axes[2].set_title("episodic return, mean ± SE")
    n = next(iter(counts)) if len(counts) == 1 else f"{min(counts)}–{max(counts)}"
    fig.suptitle(f"costar-eval on suite {suite}: {n} episodes per point (each method's runs "
                 f"pooled); SE = standard error of the mean", fontsize=10)
    _label(axes, "threshold τ (evaluated values only)", ("cost", "share of episodes", "return"))
    axes[0].legend(fontsize=8)
    return fig


def plot_thresholds(results: list[TaskResult], suite: str, path: Path) -> Path:
    """Write :func:`threshold_figure` to ``path``."""
    return _save(threshold_figure(results, suite), path)


def _label(axes: np.ndarray, xlabel: str, ylabels: tuple[str, ...]) -> None:
    ax: Axes
    for ax, label in zip(axes, ylabels, strict=True):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def load_results(path: Path) -> list[TaskResult]:
    """The per-episode results an ``eval.json`` holds, so evaluations of runs made apart can be
    reported together (``write_report`` of their concatenation)."""
    rows = json.loads(path.read_text())["per_run"]
    if any("returns" not in row for row in rows):
        raise ValueError(f"{path}: per_run rows without 'returns' and 'costs' (written before "
                         f"eval.json kept each episode): evaluate again")
    return [TaskResult(row["method"], row["run"], row["task"], row["threshold"],
                       row["returns"], row["costs"]) for row in rows]


def write_report(out: Path, results: list[TaskResult], runs: dict[str, list[Path]],
                 meta: dict[str, object]) -> dict[str, Path]:
    """Write every output into ``out``; returns their paths by kind."""
    out.mkdir(parents=True, exist_ok=True)
    per_run = [r.row() for r in results]
    merged = pooled(results)
    paths = {"json": out / "eval.json", "csv": out / "eval.csv", "table": out / "table.md",
             "training_plot": out / "training_curves.png"}
    episodes = [{**row, "returns": r.returns, "costs": r.costs}
                for row, r in zip(per_run, results, strict=True)]
    paths["json"].write_text(json.dumps({**meta, "per_run": episodes, "pooled": merged},
                                        indent=2))
    with paths["csv"].open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(per_run[0]))
        writer.writeheader()
        writer.writerows(per_run)
    mixture = meta.get("mixture")
    policies = (f"\nEach run acts as the uniform mixture of its policy snapshots from the last "
                f"{float(mixture):.0%} of its training, the episodes split evenly among them.\n"
                if mixture else "")
    paths["table"].write_text(markdown_table(merged) + policies)
    plot_training(runs, paths["training_plot"])
    if len({float(r["threshold"]) for r in merged}) > 1:
        paths["threshold_plot"] = plot_thresholds(results, str(meta.get("suite", "?")),
                                                  out / "threshold_plot.png")
    return paths
