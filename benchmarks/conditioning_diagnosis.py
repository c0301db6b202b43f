"""Where does z's switch latency come from? The features, the trunk, or the safe residual block.

    python benchmarks/conditioning_diagnosis.py          # writes conditioning-diagnosis.md

Uses ``conditioning.py probe``'s stores and encoders (``--runs``, made there when missing):
the seed-0 ``multi`` store to fit, the seed-1 store to score, encoders pretrained on the seed-0
store. Every row is the same linear probe (``costar_data.encoder.probe.Probe``) on another
feature of a k-window (k = 64), fit on windows wholly inside one constraint, scored by balanced
accuracy on the other store's such windows and by its switch latency on the other store's
switching episodes (the windows ending at steps 500, 501, ... of each; ``conditioning.py``'s
rule: the first d from which 16 consecutive steps read the new constraint; median over
episodes):

- no encoder: the mean of the window's last n derived tokens (the encoder's token layout),
  n = 4, 16, 64: how soon the features themselves show the new constraint;
- per encoder: the trunk's part of z (the transformer's pooled output through its head), the
  safe residual block E2's part (z = trunk part + E2 part), and z itself.

At t >= 500 a window is full, so z here is the online loop's (``WindowContext`` computes the
same z; ``tests/rl/rollout`` checks they agree), and its latency repeats ``conditioning.py``'s.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from _runs import emit
from conditioning import SWITCH, VARIANTS, _encoder, _header, _store, stable_latency

from costar_data.encoder import SafeTaskEncoder, load
from costar_data.encoder.features import SAFETY_COLUMNS, normalise
from costar_data.encoder.probe import (
    Probe,
    balanced_accuracy,
    constraint_windows,
    full_windows,
    schedule_label,
    windows_ending_at,
)
from costar_data.store import Store

RESULTS = Path(__file__).parent / "results" / "conditioning-diagnosis.md"
TOKEN_MEANS = (4, 16, 64)
# raw windows [W, k, F] -> each named feature of them [W, D], computed in one pass
Features = Callable[[torch.Tensor], dict[str, np.ndarray]]


def switch_windows(store: Store, k: int) -> list[tuple[str, str, torch.Tensor]]:
    """Per switching episode of ``store``: its schedule, the new constraint, and its raw
    k-windows ending at steps 500 … end."""
    out = []
    for spec in store.tasks():
        if schedule_label(spec, SWITCH - 1) == schedule_label(spec, SWITCH):
            continue
        data = store.load(spec.id)
        raw, t, ends = full_windows(data, k)
        episode = data["episode"][np.lexsort((data["t"], data["episode"]))]  # full_windows' order
        for e in np.unique(episode):
            rows = ends[(episode[ends] == e) & (t[ends] >= SWITCH)]
            out.append((spec.schedule, schedule_label(spec, SWITCH),
                        windows_ending_at(raw, rows, k)))
    return out


def token_means(encoder: SafeTaskEncoder) -> Features:
    """The mean of a window's last n derived tokens (``TOKEN_MEANS``), in the encoder's layout."""
    def means(raw: torch.Tensor) -> dict[str, np.ndarray]:
        derived = encoder.layout.derive(raw)
        return {f"mean of the last {n} derived tokens": derived[:, -n:].mean(1).numpy()
                for n in TOKEN_MEANS}
    return means


def z_parts(encoder: SafeTaskEncoder) -> Features:
    """The trunk's part of z, E2's part, and z, of full windows (``SafeTaskEncoder._z``)."""
    encoder.eval()

    def parts(raw: torch.Tensor) -> dict[str, np.ndarray]:
        with torch.no_grad():
            x = normalise(encoder.layout.derive(raw), encoder.feature_mean, encoder.feature_std)
            mask = torch.ones(x.shape[:2], dtype=torch.bool)
            trunk = encoder.trunk(x, mask)
            safety = torch.cat([x[..., SAFETY_COLUMNS], mask.unsqueeze(-1).float()], dim=-1)
            residual = encoder.residual(safety.flatten(1))
        return {"trunk part": trunk.numpy(), "E2 part": residual.numpy(),
                "z": (trunk + residual).numpy()}
    return parts


def chunked(features: Features, raw: torch.Tensor, chunk: int = 512) -> dict[str, np.ndarray]:
    pieces = [features(raw[i:i + chunk]) for i in range(0, len(raw), chunk)]
    return {name: np.concatenate([p[name] for p in pieces]) for name in pieces[0]}


def measure(features: Features, fit: tuple[torch.Tensor, np.ndarray],
            test: tuple[torch.Tensor, np.ndarray],
            switches: list[tuple[str, str, torch.Tensor]]) -> dict[str, dict[str, object]]:
    """Per named feature: the probe's held-out balanced accuracy and per-schedule latencies
    (every window set passes through ``features`` once)."""
    fitted, tested = chunked(features, fit[0]), chunked(features, test[0])
    switched = [(schedule, new, chunked(features, windows)) for schedule, new, windows in switches]
    out: dict[str, dict[str, object]] = {}
    for name in fitted:
        probe = Probe(fitted[name], fit[1])
        latency: dict[str, list[int]] = {}
        for schedule, new, values in switched:
            latency.setdefault(schedule, []).append(
                stable_latency(probe.predict(values[name]) == new))
        out[name] = {"accuracy": balanced_accuracy(test[1], probe.predict(tested[name])),
                     "latency": latency}
    return out


def _cell(values: list[float], digits: int) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--runs", default="runs/cond", help="conditioning.py's runs root")
    parser.add_argument("--env", default="PointGoal", help="environment family")
    parser.add_argument("--variants", nargs="+", default=["ours", "ours-mean"],
                        choices=VARIANTS, help="encoder variants (conditioning.py's names)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="encoder seeds")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per task per store")
    parser.add_argument("--stride", type=int, default=16, help="steps between probe windows")
    parser.add_argument("--results", type=Path, default=RESULTS, help="the report to write")
    args = parser.parse_args()
    root = Path(args.runs)
    fit_path = _store(root, args.env, "multi", 0, args.episodes)
    fit_store, test_store = Store(fit_path), Store(_store(root, args.env, "multi", 1,
                                                          args.episodes))
    encoders = {(v, s): load(_encoder(root, fit_path, v, s, None))
                for v in args.variants for s in args.seeds}
    k = next(iter(encoders.values())).config.window
    fit, test = constraint_windows(fit_store, k, args.stride), constraint_windows(test_store, k,
                                                                                 args.stride)
    switches = switch_windows(test_store, k)
    schedules = sorted({schedule for schedule, _, _ in switches})
    first = encoders[args.variants[0], args.seeds[0]]
    rows = [("no encoder", name, [result]) for name, result in
            measure(token_means(first), fit, test, switches).items()]
    for variant in args.variants:
        results: dict[str, list[dict[str, object]]] = {}
        for seed in args.seeds:
            for name, result in measure(z_parts(encoders[variant, seed]), fit, test,
                                        switches).items():
                results.setdefault(name, []).append(result)
                print(variant, seed, name, result["accuracy"], flush=True)
        rows.extend((variant, name, values) for name, values in results.items())
    lines = [f"# Where the switch latency comes from ({args.env})", "",
             *_header("python benchmarks/conditioning_diagnosis.py " + " ".join(sys.argv[1:])),
             "Balanced accuracy of the current constraint on the seed-1 store (probe fit on the "
             "seed-0 store); switch latency in steps after t = 500, median over the seed-1 "
             f"switching episodes; one value per encoder seed ({', '.join(map(str, args.seeds))})"
             f"; the token-mean rows use {args.variants[0]}'s token layout and need no encoder.",
             "", "| encoder | feature | balanced accuracy | "
             + " | ".join(f"latency {s}" for s in schedules) + " |",
             "|---|---|---:|" + "---:|" * len(schedules)]
    for encoder, name, values in rows:
        latency = [", ".join(f"{statistics.median(v['latency'][s]):g}"  # type: ignore[index]
                             for v in values) for s in schedules]
        lines.append(f"| {encoder} | {name} | {_cell([v['accuracy'] for v in values], 3)} | "
                     + " | ".join(latency) + " |")
    emit("\n".join(lines) + "\n", args.results)


if __name__ == "__main__":
    main()
