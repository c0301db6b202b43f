"""The online loop's one batched encoder call per env step: module forward against the lean path.

    python benchmarks/encoder_call.py            # writes benchmarks/results/encoder-call.md
    python benchmarks/encoder_call.py --quick    # 3 repeats of 5 calls, same table (smoke check)

For PointGoal and SwimmerVelocity token layouts (default ``EncoderConfig``: k = 64, 1 layer
since 2026-12-16, width 32 and 2 heads since 2026-12-17, recency pooling (half-life 8)
since 2026-12-21, invariant tokens; randomly initialised,
which costs the same as a trained model), one call encodes 16 windows of prepared tokens, as
``WindowContext`` does at every step. Variants:

- ``off``: ``model(tokens, mask)`` in eval mode under ``no_grad``, MHA fast path off (what
  ``encode_prepared`` ran before, and ``WindowContext``'s default);
- ``on``: the same with PyTorch's fused MHA fast path on;
- ``lean``: ``model.encode_prepared(model.project(tokens), mask)`` (``_TransformerTrunk.infer``;
  the mode switches are included; the projection is not, since the window keeps each
  transition projected from when it arrived).

Masks: ``full`` (every window has k real transitions: the loop's steady state) and ``padded``
(4 of the 16 windows start an episode: 1, 8 and 40 real steps, and one with none). Within each
repeat the variants take turns, so load from other processes hits them alike; the table gives
µs per env-step (call time / 16), median (min–max) over repeats, and the median of the
per-repeat ratios. Every cell also checks max |z_variant − z_off|.

A second table times the lean path alone (full windows, 1 thread) for encoder shapes
(``SHAPES``: the default, 2 layers, the ``wide`` default until 2026-12-17 of width 64,
4 heads, feed-forward 128, and the plain masked mean the default pooled by until 2026-12-21
instead of recency weights), taking turns within each repeat, with each shape's ratio to the
default: what a shape saves the online loop per step before its conditioning is weighed
(conditioning.md).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch

from costar_data.encoder import EncoderConfig, SafeTaskEncoder
from costar_data.encoder.features import normalise

RESULTS = Path(__file__).parent / "results" / "encoder-call.md"
ENVS = {"PointGoal": (44, 2), "SwimmerVelocity": (8, 2)}
VARIANTS = ("off", "on", "lean")
MASKS = ("full", "padded")
SHAPES = {"default": {}, "2 layers": {"layers": 2},
          "wide": {"width": 64, "heads": 4, "ff_width": 128},
          "mean pool": {"pool_halflife": 0.0}}
ENVS_PER_CALL = 16


def _mask(kind: str, k: int) -> torch.Tensor:
    mask = torch.ones(ENVS_PER_CALL, k, dtype=torch.bool)
    if kind == "padded":
        for row, real in enumerate((1, 8, 40, 0)):
            mask[row, : k - real] = False
    return mask


def _variants(model: SafeTaskEncoder, tokens: torch.Tensor
              ) -> dict[str, Callable[[torch.Tensor], torch.Tensor]]:
    """Each variant's call on ``tokens`` (normalised derived tokens) for a mask. The lean path
    reads them projected, as the online window keeps them (projected once per transition)."""
    def module(fastpath: bool) -> Callable[[torch.Tensor], torch.Tensor]:
        def call(mask: torch.Tensor) -> torch.Tensor:
            torch.backends.mha.set_fastpath_enabled(fastpath)
            with torch.no_grad():
                return model(tokens, mask)
        return call

    prepared = model.project(tokens)
    return {"off": module(False), "on": module(True),
            "lean": lambda mask: model.encode_prepared(prepared, mask)}


def _model_and_tokens(config: EncoderConfig, env: str
                      ) -> tuple[SafeTaskEncoder, torch.Tensor]:
    """A randomly initialised encoder for ``env``'s layout and 16 windows of its normalised
    derived tokens (seeded, so every cell times the same inputs)."""
    obs_dim, act_dim = ENVS[env]
    torch.manual_seed(0)
    model = SafeTaskEncoder(config, obs_dim, act_dim).eval()
    raw = torch.randn(ENVS_PER_CALL, model.config.window, model.raw_features)
    return model, normalise(model.layout.derive(raw), model.feature_mean, model.feature_std)


def _take_turns(calls_by_name: dict[str, Callable[[torch.Tensor], torch.Tensor]],
                mask: torch.Tensor, repeats: int, calls: int) -> dict[str, list[float]]:
    """µs per env-step of each call, the calls taking turns within each repeat."""
    times: dict[str, list[float]] = {name: [] for name in calls_by_name}
    for _ in range(repeats):
        for name, f in calls_by_name.items():
            start = time.perf_counter()
            for _ in range(calls):
                f(mask)
            times[name].append((time.perf_counter() - start) / calls / ENVS_PER_CALL * 1e6)
    return times


def _cell(env: str, kind: str, threads: int, repeats: int, calls: int) -> dict:
    """µs per env-step of each variant for one env layout, mask and thread count."""
    torch.set_num_threads(threads)
    model, tokens = _model_and_tokens(EncoderConfig(), env)
    mask = _mask(kind, model.config.window)
    variants = _variants(model, tokens)
    z = {name: f(mask) for name, f in variants.items()}  # also warms up
    times = _take_turns(variants, mask, repeats, calls)
    torch.backends.mha.set_fastpath_enabled(True)  # PyTorch's default
    return {"times": times,
            "diff": max(float((z[n] - z["off"]).abs().max()) for n in variants)}


def _shapes(env: str, repeats: int, calls: int) -> dict[str, list[float]]:
    """µs per env-step of the lean call (full windows, 1 thread) for each of ``SHAPES``."""
    torch.set_num_threads(1)
    mask = _mask("full", EncoderConfig().window)
    runs = {}
    for name, shape in SHAPES.items():
        runs[name] = _variants(*_model_and_tokens(EncoderConfig(**shape), env))["lean"]
        runs[name](mask)  # warm-up
    return _take_turns(runs, mask, repeats, calls)


def _fmt(values: list[float]) -> str:
    return f"{statistics.median(values):,.0f} ({min(values):,.0f}–{max(values):,.0f})"


def _ratio(times: dict[str, list[float]], num: str, den: str = "lean") -> str:
    ratios = [a / b for a, b in zip(times[num], times[den], strict=True)]
    return f"{statistics.median(ratios):.2f} ({min(ratios):.2f}–{max(ratios):.2f})"


def _report(command: str, cells: dict, shapes: dict, repeats: int, calls: tuple[int, int],
            load: tuple, rss_mib: float) -> str:
    lines = [
        "# One batched encoder call per env step: module forward vs the lean path", "",
        f"Command: `{command}`  ",
        f"Run: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, {repeats} alternating "
        f"repeats of {calls[0]} calls per cell ({calls[1]} at 2 threads); load average "
        "(1, 5, 15 min) "
        f"{', '.join(f'{v:.2f}' for v in load[0])} before, "
        f"{', '.join(f'{v:.2f}' for v in load[1])} after  ",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores shared "
        f"with other benchmarks and engineers, Python {platform.python_version()}, torch "
        f"{torch.__version__}; peak RSS of the whole run {rss_mib:.0f} MiB", "",
        f"µs per env-step = one call on {ENVS_PER_CALL} windows of k = 64 / {ENVS_PER_CALL}, "
        "median (min–max) over repeats; ratios are medians (min–max) of the per-repeat ratios "
        "(same repeat, side by side). off = module forward, MHA fast path off; on = fast path "
        "on; lean = `encode_prepared`. max |Δz| = largest difference of any variant's z from "
        "off's.", "",
        "With the load average above the core count, every call also waits for a core: "
        "absolute times are then several times a quiet machine's (`loop.md`'s encoder table "
        "was run quieter) and vary from repeat to repeat; the side-by-side ratios are the "
        "result.", "",
        "| env | mask | threads | off | on | lean | off / lean | on / lean | max abs Δz |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (env, kind, threads), cell in cells.items():
        t = cell["times"]
        lines.append(f"| {env} | {kind} | {threads} | {_fmt(t['off'])} | {_fmt(t['on'])} | "
                     f"{_fmt(t['lean'])} | {_ratio(t, 'off')} | {_ratio(t, 'on')} | "
                     f"{cell['diff']:.1e} |")
    lines += ["", "## The lean call by encoder shape (full windows, 1 thread)", "",
              "µs per env-step, median (min–max) over the same repeats; the ratio is the "
              "median (min–max) of each repeat's time over the default's.", "",
              "| env | " + " | ".join(SHAPES) + " | "
              + " | ".join(f"{n} / default" for n in SHAPES if n != "default") + " |",
              "|---|" + "---|" * (2 * len(SHAPES) - 1)]
    for env, t in shapes.items():
        lines.append(f"| {env} | " + " | ".join(_fmt(t[n]) for n in SHAPES) + " | "
                     + " | ".join(_ratio(t, n, "default") for n in SHAPES if n != "default")
                     + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=11)
    parser.add_argument("--calls", type=int, default=20, help="calls per variant per repeat")
    parser.add_argument("--quick", action="store_true", help="3 repeats of 5 calls")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.calls = 3, 5
    load_before = os.getloadavg()
    cells = {}
    # 2 threads only on full windows, with a quarter of the calls: on this shared 2-core
    # machine a 2-thread call waits for a free core and takes many times longer.
    quarter = max(1, args.calls // 4)
    for threads, masks, calls in ((1, MASKS, args.calls), (2, ("full",), quarter)):
        for env in ENVS:
            for kind in masks:
                cells[env, kind, threads] = cell = _cell(env, kind, threads, args.repeats,
                                                         calls)
                print(env, kind, threads,
                      {n: round(statistics.median(v)) for n, v in cell["times"].items()},
                      flush=True)
    shapes = {env: _shapes(env, args.repeats, args.calls) for env in ENVS}
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    command = "python benchmarks/encoder_call.py" + (" --quick" if args.quick else "")
    if not args.quick and (args.repeats, args.calls) != (11, 20):
        command += f" --repeats {args.repeats} --calls {args.calls}"
    report = _report(command, cells, shapes, args.repeats, (args.calls, quarter),
                     (load_before, os.getloadavg()), rss_mib)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report)
    print(report)


if __name__ == "__main__":
    main()
