"""How each view of the online z (``costar-finetune --z-source``) follows a switch of the cost
function, and how much of z's within-constraint movement it passes to the policy.

    python benchmarks/z_views.py --encoder ENCODER.pt --fit STORE --test STORE

``--fit`` and ``--test``: two ``costar-collect --suite multi`` stores of other seeds (the
encoder's own training store may be the fit one, as in ``conditioning.py probe``). The
current-constraint probe of ``conditioning.py`` (``costar_data.encoder.probe``) is fit on z of
the fit store's windows. Every test episode is then replayed from step 0 as one env of a
single ``WindowContext`` seen through each view (``rollout.z_sources.z_view``, lag 0), and per
view the report gives:

- the steps at which the z the policy sees changes, per 1000 steps, within a constraint (the
  first 500 steps of every episode, and the last 500 of those that do not switch), after the
  first full window: ``own`` changes every step, ``held`` never;
  with ``--last N`` on a run's store (``costar-finetune`` appends its rollouts), this is under
  that policy's own cost events;
- the share of steps from 500 on of non-switching episodes whose z the probe reads right;
- the switch latency of each switching schedule, as ``conditioning.py`` measures it (first
  step after 500 from which the probe reads the new constraint on 16 steps running; 500 when
  never), median over episodes, and how many never read it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from _runs import emit
from conditioning import FIELDS, SWITCH, _header, stable_latency, stacked_episodes

from costar_data.encoder import load
from costar_data.encoder.model import SafeTaskEncoder
from costar_data.encoder.probe import Probe, current_constraint_probe
from costar_data.rl.rollout.context import DEFAULT_CONTEXT, WindowContext
from costar_data.rl.rollout.z_sources import z_view
from costar_data.store import Store

RADII = (1.5, 2.0, 2.5)


def replay(encoder: SafeTaskEncoder, steps: dict[str, np.ndarray], source: str,
           radius: float, probe: Probe) -> tuple[np.ndarray, np.ndarray]:
    """Per episode and step: whether the view's z changed from the step before, and the
    probe's reading of it."""
    episodes, length = steps["obs"].shape[:2]
    view = z_view(WindowContext(episodes, encoder), source, 0, radius)
    view.begin(steps["threshold"][:, 0])
    changed = np.zeros((episodes, length), bool)
    reads = []
    before = view.value().numpy()
    for t in range(length):
        view.observe(*(steps[name][:, t] for name in FIELDS))
        z = view.value().numpy()
        changed[:, t] = np.any(z != before, axis=1)
        before = z
        reads.append(probe.predict(z))
    return changed, np.stack(reads, axis=1)


def view_row(name: str, changed: np.ndarray, reads: np.ndarray, k: int, schedule: list[str],
             new: list[str], switches: np.ndarray) -> tuple[str, dict[str, str]]:
    right = reads[:, SWITCH:] == np.asarray(new)[:, None]
    within = np.concatenate([changed[:, k:SWITCH].ravel(), changed[~switches, SWITCH:].ravel()])
    latency: dict[str, str] = {}
    for label in sorted({s for s, sw in zip(schedule, switches, strict=True) if sw}):
        rows = [i for i, s in enumerate(schedule) if s == label]
        values = [stable_latency(right[i]) for i in rows]
        never = sum(v == right.shape[1] for v in values)
        latency[label] = f"{np.median(values):g} (never {never}/{len(values)})"
    steady = f"{right[~switches].mean():.3f}" if (~switches).any() else "–"
    cells = f"| {name} | {1000 * within.mean():.1f} | {steady} |"
    return cells, latency


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--encoder", type=Path, required=True, help="encoder checkpoint")
    p.add_argument("--fit", type=Path, required=True, help="multi store the probe is fit on")
    p.add_argument("--test", type=Path, required=True, help="multi store replayed")
    p.add_argument("--radii", type=float, nargs="+", default=list(RADII),
                   help=f"--z-hold-radius values of held-until-moved (default: {RADII})")
    p.add_argument("--last", type=int, default=None,
                   help="replay only each task's last N episodes of --test (e.g. a trained "
                        "policy's own rollouts in a run's store; default: all)")
    p.add_argument("--results", type=Path, default=None, help="results file (default: stdout)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    encoder = load(args.encoder)
    fitted = current_constraint_probe(encoder, Store(args.fit), Store(args.test), 16)
    steps, schedule, new, switches = stacked_episodes(Store(args.test), switching_only=False,
                                                        last=args.last)
    unused = DEFAULT_CONTEXT.z_hold_radius  # own and held have no radius
    views = [("own", "own", unused), ("held", "held", unused)] + [
        (f"held-until-moved, radius {r:g}", "held-until-moved", r) for r in args.radii]
    rows, latencies = [], []
    for name, source, radius in views:
        changed, reads = replay(encoder, steps, source, radius, fitted.probe)
        cells, latency = view_row(name, changed, reads, encoder.config.window, schedule, new,
                                  switches)
        rows.append(cells)
        latencies.append(latency)
    labels = list(latencies[0])
    command = "python benchmarks/z_views.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = ["# Views of the online z: switch latency and within-constraint movement", "",
             *_header(command),
             f"Encoder `{args.encoder}`; probe fit on `{args.fit}` (balanced accuracy "
             f"{fitted.accuracy:.3f} on `{args.test}`'s windows); {len(schedule)} episodes "
             f"of `{args.test}` replayed ({int(switches.sum())} switching at step {SWITCH}).", "",
             "| view | z changes per 1000 steps within a constraint | read right, steps ≥ 500 "
             "of non-switching episodes | " + " | ".join(f"latency {s}" for s in labels) + " |",
             "|---|---:|---:|" + "---:|" * len(labels)]
    lines += [cells + "".join(f" {lat[s]} |" for s in labels)
              for cells, lat in zip(rows, latencies, strict=True)]
    text = "\n".join(lines) + "\n"
    emit(text, args.results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
