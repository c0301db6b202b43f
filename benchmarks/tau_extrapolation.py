"""Does z order τ beyond the τ its encoder was trained on? What a policy on z sees at new τ.

    python benchmarks/tau_extrapolation.py --store STORE --encoder narrow=PATH --encoder span=PATH

COSTAR's policy reads τ only through z. The OOD thresholds of the study (10, 15, 35, 40) lie
outside the training range τ ∈ [20, 30], so what matters is z at a τ the encoder may never have
seen. For each encoder: windows of k transitions from ``--store``'s tasks with τ in the training
range; a linear map z → τ fit on half of them (R² on the other half says how well z reads τ
inside the range); then the held-out windows with their τ column replaced by each probed τ (the
behaviour in the window stays the same, so only τ's path through the encoder changes), and:

- ``τ read``: the linear map's mean reading: does z keep τ's order outside the range?
- ``|z| ×``: mean norm of z against the in-range windows' mean norm;
- ``max σ``: per window, the largest |z_i − μ_i| / σ_i over z's dims, with μ, σ of the in-range
  windows (mean over windows): what the policy's input normaliser sees (it clips at ±10);
- ``cos +0.2``: per window, the cosine between z at τ and at τ + 0.2 (mean over windows): does
  a small step in τ keep z where it was (near 1), or send it elsewhere?
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
from pathlib import Path

import numpy as np
import torch
from _runs import emit

from costar_data.encoder import load as load_encoder
from costar_data.encoder.model import SafeTaskEncoder
from costar_data.encoder.probe import full_windows, windows_ending_at
from costar_data.store import Store
from costar_data.tasks import TRAIN_TAU_RANGE

RESULTS = Path(__file__).parent / "results" / "tau-extrapolation.md"
PROBED = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
TAU_COLUMN = -1  # the raw token's last column (features.TOKEN_FIELDS)
NEIGHBOUR = 0.2  # τ step of the cos row (the train suite's closest pair, 20.2 and 20.4)


def in_range_windows(store: Store, k: int, per_task: int, seed: int
                     ) -> tuple[torch.Tensor, np.ndarray]:
    """Raw windows ``[W, k, F]`` (full, within one episode) of the tasks whose τ lies in the
    training range, ``per_task`` drawn from each, and their τ."""
    rng = np.random.default_rng(seed)
    low, high = TRAIN_TAU_RANGE
    windows, taus = [], []
    for spec in store.tasks():
        if not low <= spec.threshold <= high:
            continue
        raw, _, ends = full_windows(store.load(spec.id), k)
        ends = rng.choice(ends, size=min(per_task, len(ends)), replace=False)
        windows.append(windows_ending_at(raw, ends, k))
        taus += [spec.threshold] * len(ends)
    if not windows:
        raise SystemExit(f"{store.path}: no task with τ in {TRAIN_TAU_RANGE}")
    return torch.cat(windows), np.asarray(taus)


def measure(path: str, store: Store, per_task: int, seed: int) -> dict:
    encoder = load_encoder(path)
    windows, tau = in_range_windows(store, encoder.config.window, per_task, seed)
    z = encoder.encode(windows).numpy()
    half = np.random.default_rng(seed).permutation(len(z))
    fit, held = half[: len(z) // 2], half[len(z) // 2:]
    design = np.c_[z, np.ones(len(z))]
    coef, *_ = np.linalg.lstsq(design[fit], tau[fit], rcond=None)
    residual = ((design[held] @ coef - tau[held]) ** 2).sum()
    r2 = 1.0 - residual / ((tau[held] - tau[held].mean()) ** 2).sum()
    mu, sigma, norm = z[fit].mean(0), z[fit].std(0), np.linalg.norm(z[fit], axis=1).mean()
    rows = []
    for probe in PROBED:
        zp, zn = (encoder.encode(_with_tau(windows[torch.as_tensor(held)], tau)).numpy()
                  for tau in (probe, probe + NEIGHBOUR))
        cos = (zp * zn).sum(1) / (np.linalg.norm(zp, axis=1) * np.linalg.norm(zn, axis=1))
        rows.append({"tau": probe, "read": float((np.c_[zp, np.ones(len(zp))] @ coef).mean()),
                     "norm": float(np.linalg.norm(zp, axis=1).mean() / norm),
                     "sigma": float(np.abs((zp - mu) / sigma).max(1).mean()),
                     "cos": float(cos.mean())})
    return {"r2": float(r2), "windows": len(z), "rows": rows,
            "trained_taus": sorted(set(store_taus(encoder)))}


def _with_tau(windows: torch.Tensor, tau: float) -> torch.Tensor:
    """The same windows with every step's τ set to ``tau``."""
    moved = windows.clone()
    moved[..., TAU_COLUMN] = tau
    return moved


def store_taus(encoder: SafeTaskEncoder) -> list[float]:
    """τ of the tasks the encoder was pretrained on (its checkpoint's task ids)."""
    ids = encoder.metadata.get("tasks") or []
    return [float(i.rsplit("tau=", 1)[1]) for i in ids if "tau=" in i]


def write(args: argparse.Namespace, results: dict[str, dict], command: str) -> None:
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = ["# z at thresholds outside the encoder's τ range", "",
             f"Command: `{command}`  ",
             f"Run: {now}; machine {platform.machine()}, Python {platform.python_version()}. "
             f"Windows: `{args.store}`, tasks with τ in {list(TRAIN_TAU_RANGE)}, "
             f"{args.per_task} per task; columns as in the script's docstring.", ""]
    for name, r in results.items():
        trained = r["trained_taus"]
        span = f"τ {min(trained):g}–{max(trained):g}" if trained else "τ range unknown"
        lines += [f"## {name}: `{args.encoder_paths[name]}`", "",
                  f"Pretrained on {span}; in-range R² of the linear map z → τ: "
                  f"{r['r2']:.3f} ({r['windows']} windows, half held out).", "",
                  "| τ | " + " | ".join(f"{row['tau']:g}" for row in r["rows"]) + " |",
                  "|---|" + "---|" * len(r["rows"]),
                  "| τ read | " + " | ".join(f"{row['read']:.1f}" for row in r["rows"]) + " |",
                  "| \\|z\\| × | " + " | ".join(f"{row['norm']:.1f}" for row in r["rows"]) + " |",
                  "| max σ | " + " | ".join(f"{row['sigma']:.1f}" for row in r["rows"]) + " |",
                  f"| cos +{NEIGHBOUR:g} | " + " | ".join(f"{row['cos']:.2f}" for row in r["rows"])
                  + " |", ""]
    emit("\n".join(lines), args.results)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--store", required=True, help="store whose windows are probed")
    p.add_argument("--encoder", action="append", required=True, metavar="NAME=PATH",
                   help="an encoder checkpoint to measure (repeat for several)")
    p.add_argument("--per-task", type=int, default=150, help="windows per in-range task")
    p.add_argument("--seed", type=int, default=0, help="seed of the window draws and split")
    p.add_argument("--results", type=Path, default=RESULTS, help="the report to write")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    args.encoder_paths = dict(item.split("=", 1) for item in args.encoder)
    store = Store(args.store)
    results = {name: measure(path, store, args.per_task, args.seed)
               for name, path in args.encoder_paths.items()}
    for name, r in results.items():
        print(name, f"R² {r['r2']:.3f}", " ".join(f"{row['tau']:g}:{row['read']:.1f}/"
                                                   f"{row['sigma']:.1f}σ" for row in r["rows"]))
    command = "python benchmarks/tau_extrapolation.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    write(args, results, command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
