"""What does z carry into the policy: the task's τ, or the window's recent cost events?

    python benchmarks/z_content.py --encoders ENCODER.pt ... --fit STORE --test STORE

For full k-windows ending every ``--stride`` steps in two stores of the train suite (the
policy's own rollouts, e.g. two seeds' online stores of a study), z and its two parts
(``conditioning_diagnosis.z_parts``: the trunk's part and the safe residual block E2's,
z = trunk part + E2 part), standardised per dimension with the fit store's statistics as the
policy's input normaliser does. Reported twice: fit on the even episodes of the fit store and
scored on its odd ones (the same tasks), and fit on the fit store and scored on the test store
(another seed's train τ):

- the share of the standardised z's variance between tasks (the task means' variance over the
  total, summed over dims): what a policy could read as "which τ" against what moves within an
  episode;
- R² of regressions fit on the fit store, linear (ridge) and an MLP of the policy's shape: of
  τ, and of the window's summed cost and its cost over the last 8 steps, each less its task's
  mean (how closely z follows the latest cost events beyond what the task alone predicts).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from _runs import emit
from conditioning import _header
from conditioning_diagnosis import Features, chunked, z_parts

from costar_data.encoder import load
from costar_data.encoder.probe import full_windows, windows_ending_at
from costar_data.store import Store

RECENT = 8  # steps of "the latest cost events"
RIDGE = 1e-3


WINDOW_COST, RECENT_COST = "window cost − task mean", f"last-{RECENT} cost − task mean"


def windows(store: Store, k: int, stride: int
            ) -> tuple[list[torch.Tensor], dict[str, np.ndarray]]:
    """Raw full windows of every task (ending every ``stride`` steps) and their targets."""
    raws: list[torch.Tensor] = []
    targets: dict[str, list] = {"task": [], "episode": [], "tau": [], WINDOW_COST: [],
                                RECENT_COST: []}
    for number, spec in enumerate(store.tasks()):
        data = store.load(spec.id)
        raw, t, ends = full_windows(data, k)
        ends = ends[t[ends] % stride == stride - 1]
        order = np.lexsort((data["t"], data["episode"]))  # full_windows' order
        cost = data["cost"][order]
        targets["episode"].append(data["episode"][order][ends])
        raws.append(windows_ending_at(raw, ends, k))
        targets["task"].append(np.full(len(ends), number))
        targets["tau"].append(np.full(len(ends), spec.threshold))
        for name, steps in ((WINDOW_COST, k), (RECENT_COST, RECENT)):
            summed = np.array([cost[e - steps + 1:e + 1].sum() for e in ends])
            targets[name].append(summed - summed.mean())  # within its task: what τ cannot say
    return raws, {name: np.concatenate(v).astype(float) for name, v in targets.items()}


def _features(features: Features, raws: list[torch.Tensor]) -> dict[str, np.ndarray]:
    """Every feature of ``features`` over all windows, task by task."""
    parts: dict[str, list[np.ndarray]] = {}
    for raw in raws:
        for part, values in chunked(features, raw).items():
            parts.setdefault(part, []).append(values)
    return {part: np.concatenate(v) for part, v in parts.items()}


def between_task_share(z: np.ndarray, task: np.ndarray) -> float:
    """Variance of the per-task means of z over z's total variance (summed over dims)."""
    means = np.stack([z[task == i].mean(0) for i in np.unique(task)])
    weights = np.array([(task == i).mean() for i in np.unique(task)])
    between = (weights[:, None] * (means - z.mean(0)) ** 2).sum()
    return float(between / z.var(0).sum())


def ridge_r2(z_fit: np.ndarray, y_fit: np.ndarray, z_test: np.ndarray, y_test: np.ndarray
             ) -> float:
    """Held-out R² of a ridge regression y ~ z (with intercept)."""
    def design(z: np.ndarray) -> np.ndarray:
        return np.hstack([z, np.ones((len(z), 1))])
    x = design(z_fit)
    w = np.linalg.solve(x.T @ x + RIDGE * len(x) * np.eye(x.shape[1]), x.T @ y_fit)
    residual = y_test - design(z_test) @ w
    return float(1.0 - residual.var() / y_test.var())


def mlp_r2(z_fit: np.ndarray, y_fit: np.ndarray, z_test: np.ndarray, y_test: np.ndarray,
           steps: int = 500) -> float:
    """Held-out R² of an MLP y ~ z (2 × 64 tanh, the policy's shape): what a network on z could
    read that a linear map cannot."""
    torch.manual_seed(0)
    mean, std = y_fit.mean(), y_fit.std() + 1e-8
    x, y = torch.as_tensor(z_fit, dtype=torch.float32), torch.as_tensor((y_fit - mean) / std,
                                                                        dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.Tanh(),
                              torch.nn.Linear(64, 64), torch.nn.Tanh(), torch.nn.Linear(64, 1))
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(steps):
        optimiser.zero_grad()
        loss = torch.nn.functional.mse_loss(net(x)[:, 0], y)
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        predicted = net(torch.as_tensor(z_test, dtype=torch.float32))[:, 0].numpy() * std + mean
    return float(1.0 - (y_test - predicted).var() / y_test.var())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--encoders", nargs="+", required=True, help="encoder checkpoints (the same "
                   "window k)")
    p.add_argument("--fit", type=Path, required=True, help="store the regressions are fit on")
    p.add_argument("--test", type=Path, required=True, help="store they are scored on")
    p.add_argument("--stride", type=int, default=16, help="steps between window ends")
    p.add_argument("--results", type=Path, default=None, help="results file (default: print)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # small regressions: a second thread only waits on a busy machine
    encoders = {path: load(path) for path in args.encoders}
    stores = {k: (windows(Store(args.fit), k, args.stride), windows(Store(args.test), k,
                                                                    args.stride))
              for k in {e.config.window for e in encoders.values()}}
    command = "python benchmarks/z_content.py " + " ".join(sys.argv[1:] if argv is None else argv)
    (_, fit_y), (_, test_y) = next(iter(stores.values()))
    predicted = [name for name in fit_y if name not in ("task", "episode")]
    even = fit_y["episode"] % 2 == 0
    splits = [(True, f"fit on the even episodes of `{args.fit}`, scored on its odd ones "
                     f"({even.sum()} / {(~even).sum()} windows)"),
              (False, f"fit on `{args.fit}`, scored on `{args.test}` (another seed's τ; "
                      f"{len(fit_y['task'])} / {len(test_y['task'])} windows)")]
    features = {path: tuple(_features(z_parts(encoder), raw) for raw, _ in
                            stores[encoder.config.window]) for path, encoder in encoders.items()}
    lines = []
    for within, title in splits:
        lines += [f"**{title}**", "",
                  "| encoder | feature | share of variance between tasks | "
                  + " | ".join(f"R² {name} (linear / MLP)" for name in predicted) + " |",
                  "|---|---|---:|" + "---:|" * len(predicted)]
        for path, encoder in encoders.items():
            (_, fit_y), (_, test_y) = stores[encoder.config.window]
            fit_z, test_z = features[path]
            if within:  # held-out episodes of the same tasks
                test_z = fit_z
                keep = fit_y["episode"] % 2 == 0
                fit_z, test_z = ({p: v[rows] for p, v in fit_z.items()} for rows in (keep, ~keep))
                fit_y, test_y = ({n: v[rows] for n, v in fit_y.items()} for rows in (keep, ~keep))
            for part in fit_z:
                mean, std = fit_z[part].mean(0), fit_z[part].std(0) + 1e-8
                zf, zt = (fit_z[part] - mean) / std, (test_z[part] - mean) / std
                r2 = [f"{ridge_r2(zf, fit_y[name], zt, test_y[name]):.3f} / "
                      f"{mlp_r2(zf, fit_y[name], zt, test_y[name]):.3f}" for name in predicted]
                lines.append(f"| `{path}` | {part} | "
                             f"{between_task_share(zt, test_y['task']):.3f} | "
                             + " | ".join(r2) + " |")
        lines.append("")
    lines = ["# What z carries: τ or the latest cost events", "", *_header(command), *lines]
    text = "\n".join(lines) + "\n"
    emit(text, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
