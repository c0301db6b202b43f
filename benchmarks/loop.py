"""Training throughput of the online loop (``costar-finetune``) and where its time goes.

    python benchmarks/loop.py            # full run, writes benchmarks/results/loop.md
    python benchmarks/loop.py --quick    # one short repeat, same table (smoke check)
    python benchmarks/loop.py --variants costar --base 6d4b6ca   # and that commit's, in turn

For PointGoal and SwimmerVelocity, in the same run, each variant trains one or more full epochs
through ``costar_data.rl.loop.train`` (rollout, store writes, CRPO/CUP update, logs, checkpoint):

- ``costar``: CRPO on (s, z), frozen encoder (default ``EncoderConfig``: k = 64, 1 layer,
  width 32; randomly initialised, which costs the same as a trained one), sync vector env, the
  default ``--z-lag 1``: each step's window update and batched encoder call run on torch's
  inter-op thread while the envs step, and the policy acts on z of each env's last 64
  transitions up to the previous one;
- ``costar-lag0``: the same with ``--z-lag 0``: z of the latest window, the call on the step's
  critical path;
- ``costar-k32``: the default with a k = 32 encoder (half the tokens per window), to show what
  the window length costs (a variant, not the default);
- ``costar-2layer``: the default with 2 transformer layers (same k = 64 and width; the default
  until 2026-12-16): what the encoder's depth costs; its probe accuracy and switch latency
  are in conditioning.md;
- ``costar-paper``: the default with the paper's raw tokens (``tokens="paper"``): what the
  invariant token features cost the online loop (issue 10's budget: at most 10 % per step);
- ``costar-wide``: the default with the wider transformer it had until 2026-12-17 (width 64,
  4 heads, feed-forward 128): what the width costs; its probe accuracy and switch latency are
  in conditioning.md (``ours-wide``);
- ``costar-tau``: the default with the ``invariant-tau`` token layout (Fourier features of τ
  added): what those features cost the online loop;
- ``costar-nocost``: the default with the ``invariant-tau-nocost`` layout (``costar-tau``'s with
  the window's cost zeroed first): what zeroing it costs;
- ``costar-notau``: the default with the ``invariant-notau`` layout (τ zeroed first): what
  zeroing τ costs;
- ``mcrpo``: CRPO on (s, τ), no encoder, sync;
- ``mcrpo-rate``: CRPO on (s, budget per step left), ``--threshold-input budget-rate``: what
  that input costs;
- ``mcup``: CUP on (s, τ), sync (its OmniSafe defaults do 40 passes of minibatch 64).

Every run is a fresh subprocess (its own peak RSS, children included for async), variants take
turns within each repeat so load from other processes hits them alike, and the table reports
medians of the repeats with min–max, and each ratio to MCRPO is the median of the repeats'
side-by-side ratios (the machine's speed drifts between repeats). env-steps/s counts every
second of ``train`` (setup, rollout, update, checkpoint) at the default cadence of the
evaluation curve: a run of one epoch evaluates once after it, a long run once every
``--eval-every`` 5 epochs, so the rate is env steps / (wall − eval + eval / 5), the long run's
mean per epoch. With ``--epochs 2`` or more the table adds the *steady* rate: the epochs after
the first alone (their times from the run's ``progress.csv``), what a long run sees once setup
and the first call of each TorchScript trace are paid. The split buckets are the loop's own
timers, eval at that cadence; ``other`` is the rest of the wall time (env and encoder setup,
logs, checkpoint). Every repeat's measurements go to ``loop.json`` beside the report. One
batched encoder call alone (module forward vs the inference path) is timed by
``benchmarks/encoder_call.py``.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _runs import emit

RESULTS = Path(__file__).parent / "results" / "loop.md"
ENVS = {"PointGoal": (44, 2), "SwimmerVelocity": (8, 2)}
VARIANTS = {
    "costar": {"algo": "costar", "vector": "sync"},
    "costar-lag0": {"algo": "costar", "vector": "sync", "z_lag": 0},
    "costar-k32": {"algo": "costar", "vector": "sync"},
    "costar-2layer": {"algo": "costar", "vector": "sync"},
    "costar-paper": {"algo": "costar", "vector": "sync"},
    "costar-wide": {"algo": "costar", "vector": "sync"},
    "costar-tau": {"algo": "costar", "vector": "sync"},
    "costar-nocost": {"algo": "costar", "vector": "sync"},
    "costar-notau": {"algo": "costar", "vector": "sync"},
    "mcrpo": {"algo": "mcrpo", "vector": "sync"},
    "mcrpo-rate": {"algo": "mcrpo", "vector": "sync", "threshold_input": "budget-rate"},
    "mcup": {"algo": "mcup", "vector": "sync"},
}
# Encoder architecture per variant (default EncoderConfig otherwise).
ENCODERS = {"costar-k32": {"window": 32}, "costar-2layer": {"layers": 2},
            "costar-paper": {"tokens": "paper"},
            "costar-wide": {"width": 64, "heads": 4, "ff_width": 128},
            "costar-tau": {"tokens": "invariant-tau"},
            "costar-nocost": {"tokens": "invariant-tau-nocost"},
            "costar-notau": {"tokens": "invariant-notau"}}
BUCKETS = ("env", "encoder", "policy", "buffers", "store", "update", "eval", "other")
TARGET = 2500  # env-steps/s on PointGoal, issue #5


def _worker(spec: dict) -> dict:
    """One training run in this (fresh) process; returns its measurements."""
    import torch

    from costar_data.encoder import EncoderConfig, SafeTaskEncoder, save_checkpoint
    from costar_data.rl.config import RLConfig
    from costar_data.rl.loop import LoopConfig, train

    work = Path(spec["work"])
    obs_dim, act_dim = ENVS[spec["env"]]
    encoder = work / f"encoder-{spec['env']}.pt"
    torch.manual_seed(0)
    arch = EncoderConfig(**ENCODERS.get(spec["variant"], {}))
    save_checkpoint(encoder, SafeTaskEncoder(arch, obs_dim, act_dim))
    cfg = LoopConfig(store=str(work / "store"), out=str(work / "run"), env=spec["env"],
                     encoder=str(encoder), steps=spec["steps"], envs=spec["envs"],
                     progress=False, rl=RLConfig(steps_per_epoch=spec["steps_per_epoch"]),
                     **VARIANTS[spec["variant"]])
    started = time.perf_counter()
    result = train(cfg)
    wall = time.perf_counter() - started
    timings = dict(result.timings)
    timings.pop("rollout")  # the learner's wait for the rollout: the buckets above, summed
    timings.pop("checkpoint", None)  # small; "other" has always held it
    timings["other"] = wall - sum(timings.values())
    wall -= timings["eval"] * (1 - 1 / cfg.eval_every)  # a curve point per eval_every epochs
    timings["eval"] /= cfg.eval_every
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"wall": wall, "env_steps": result.env_steps, "timings": timings,
            "steady": _steady(work / "run" / "progress.csv", spec["steps_per_epoch"],
                              cfg.eval_every),
            "peak_rss_mib": peak / 1024, "children_peak_rss_mib": children / 1024}


def _steady(progress: Path, epoch_steps: int, eval_every: int) -> dict | None:
    """Env steps and wall seconds of the epochs after the first (from the run's progress.csv),
    eval at the long run's cadence: what a long run sees once one-time costs are paid (setup,
    and the first calls of each TorchScript trace, ~0.15-0.3 s each); None for one epoch."""
    with progress.open() as f:
        later = list(csv.DictReader(f))[1:]
    if not later:
        return None
    wall = sum(epoch_steps / float(row["charts/steps_per_s"])
               - float(row["time/eval"]) * (1 - 1 / eval_every) for row in later)
    return {"env_steps": epoch_steps * len(later), "wall": wall}


ROOT = Path(__file__).resolve().parent.parent
BASE = "@base"  # suffix of the variants run from the ``--base`` commit


def _run(spec: dict, tree: Path = ROOT) -> dict:
    """One run in a fresh subprocess, of the code in ``tree`` (this tree, or a worktree of
    ``--base``)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, str(tree / "benchmarks" / "loop.py"), "--worker",
                          json.dumps(spec)], capture_output=True, text=True, check=False,
                         env=env, cwd=tree)
    if out.returncode != 0:
        raise RuntimeError(f"{spec['variant']} on {spec['env']} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _fmt_range(values: list[float]) -> str:
    return f"{statistics.median(values):,.0f} ({min(values):,.0f}–{max(values):,.0f})"


def _rate(run: dict, steady: bool = False) -> float:
    part = run["steady"] if steady else run
    return part["env_steps"] / part["wall"]


def _ratios(runs: list[dict], base: list[dict], steady: bool = False) -> list[float]:
    """Each repeat's env-steps/s over the base variant's in the same repeat (side by side)."""
    return [_rate(a, steady) / _rate(b, steady) for a, b in zip(runs, base, strict=True)]


def _fmt_ratio(ratios: list[float]) -> str:
    return f"{statistics.median(ratios):.2f} ({min(ratios):.2f}–{max(ratios):.2f})"


def _report(args: argparse.Namespace, results: dict, load: tuple) -> str:
    command = "python benchmarks/loop.py" + (" --quick" if args.quick else "")
    if args.epochs != 1:
        command += f" --epochs {args.epochs}"
    if args.repeats != 3 and not args.quick:
        command += f" --repeats {args.repeats}"
    steady = args.epochs > 1
    if set(args.variants) != set(VARIANTS):
        command += " --variants " + " ".join(args.variants)
    if args.base:
        command += f" --base {args.base}"
    lines = [
        "# Online loop throughput (costar-finetune)", "",
        f"Command: `{command}`  ",
        f"Run: {args.envs} envs, {args.steps_per_epoch} env steps per epoch, {args.epochs} "
        f"epoch(s) per run, {args.repeats} repeat(s) per variant (variants take turns, in an order "
        "that rotates per repeat), "
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; 1-min load average "
        f"{load[0]:.2f} before, {load[1]:.2f} after  ",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        f"(shared with the rest of the team), Python {platform.python_version()}; torch 1 "
        "intra-op thread (`--threads 1`, the default)", "",
        "env-steps/s = env steps / wall seconds of the whole `train()` call (setup, rollout, "
        "store writes, update, logs, checkpoint), median (min–max) over repeats; vs mcrpo = "
        "median (min–max) of each repeat's ratio to MCRPO in the same repeat. The split is "
        "the share of that wall time in each of the loop's timers (median run): env = "
        "`VectorEnv.step`; encoder = window update + the step's wait for its batched encoder "
        "call (with --z-lag 1 only what the env step did not overlap); policy "
        "= actor sampling; buffers = rollout/episode buffers; store = `write_episode` and "
        "window resets at episode ends; update = GAE + CRPO/CUP step + critics; eval = the "
        "evaluation curve (deterministic policy on 4 fixed test tasks); other = the rest "
        "(env/encoder setup, logs, checkpoint). A run of one epoch evaluates once, a long run "
        "once per `--eval-every` 5 epochs: wall time and eval are counted at that cadence "
        "(wall − eval + eval / 5, the long run's mean epoch). "
        f"Target: ≥ {TARGET:,} env-steps/s on PointGoal (issue #5); peer: OmniSafe 0.5 CRPO "
        "~226 env-steps/s on Safety-Gymnasium PointGoal1 (DESIGN.md, measured earlier, not in "
        "this run).", "",
    ]
    if steady:
        lines += ["steady = the same for the epochs after the first (each epoch's time from the "
                  "run's progress.csv, eval at the same cadence): what a long run such as the "
                  "study's 50 epochs sees, once the setup and the first calls of each "
                  "TorchScript trace (~0.15–0.3 s each, `TracedCalls`) are paid. The split is of "
                  "the whole call.", ""]
    rates = ["env-steps/s", "vs mcrpo"] + (["steady env-steps/s", "steady vs mcrpo"]
                                           if steady else [])
    lines += ["| env | variant | " + " | ".join(rates + list(BUCKETS))
              + " | peak RSS MiB (+ workers) |",
              "|---" * (3 + len(rates) + len(BUCKETS)) + "|"]
    for env in ENVS:
        for variant, runs in results[env].items():
            base = results[env]["mcrpo" + (BASE if variant.endswith(BASE) else "")]
            mid = sorted(runs, key=_rate)[len(runs) // 2]
            split = [f"{100 * mid['timings'][b] / mid['wall']:.0f} %" for b in BUCKETS]
            rss = max(r["peak_rss_mib"] for r in runs)
            kids = max(r["children_peak_rss_mib"] for r in runs)
            rss_text = f"{rss:.0f}" + (f" (+{kids:.0f} children)" if kids > 1 else "")
            cells = [_fmt_range([_rate(r) for r in runs]), _fmt_ratio(_ratios(runs, base))]
            if steady:
                cells += [_fmt_range([_rate(r, True) for r in runs]),
                          _fmt_ratio(_ratios(runs, base, True))]
            lines.append(f"| {env} | {variant} | " + " | ".join(cells + split)
                         + f" | {rss_text} |")
    lines.append("")
    for env in ENVS:
        for variant in ("costar", "costar-2layer", "costar-wide"):
            if variant not in results[env]:
                continue
            for kind in ("whole call", "steady") if steady else ("whole call",):
                ratio = statistics.median(_ratios(results[env][variant], results[env]["mcrpo"],
                                                  kind == "steady"))
                lines.append(f"- {env}: {variant} at {ratio:.2f}x MCRPO's env-steps/s, {kind} "
                             f"(median of the repeats' side-by-side ratios; target ≥ 0.8x: "
                             f"{'met' if ratio >= 0.8 else 'NOT met'}).")
    features = (("costar", "costar-paper", "the invariant token features", "the paper's tokens"),
                ("costar-tau", "costar", "the Fourier features of τ", "the invariant tokens"),
                ("costar-nocost", "costar-tau", "zeroing the cost", "the Fourier-τ tokens"),
                ("costar-notau", "costar", "zeroing τ", "the invariant tokens"),
                ("mcrpo-rate", "mcrpo", "the budget-rate input", "τ"))
    for env in ENVS:
        for variant, base, what, against in features:
            if {variant, base} <= set(results[env]):
                slower = 1 - statistics.median(_ratios(results[env][variant], results[env][base]))
                lines.append(f"- {env}: {what} cost {slower:+.1%} of the loop's env-steps/s "
                             f"against {against} (negative: faster; budget 10 %: "
                             f"{'met' if slower <= 0.1 else 'NOT met'}).")
    for env in ENVS:
        for variant in (v for v in results[env] if v + BASE in results[env]):
            ratios = _ratios(results[env][variant], results[env][variant + BASE])
            lines.append(f"- {env}: {variant} at {_fmt_ratio(ratios)}x the env-steps/s of "
                         f"{args.base} (current / base, median (min–max) of the repeats' "
                         "side-by-side ratios).")
    lines += ["", "`--z-lag 1` gains only where a second core is free while the envs step: "
              "compare the load averages above (a 1-min load of 2 or more on these 2 cores "
              "means the other core was busy)."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--steps-per-epoch", type=int, default=20_000)
    parser.add_argument("--epochs", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="4,000-step epochs, 1 repeat")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS),
                        help="variants to run (mcrpo always runs: the ratios are to it)")
    parser.add_argument("--base", help="git ref: also run every variant from that commit (a "
                        "temporary git worktree), named <variant>@base, taking turns with the "
                        "current tree's")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(_worker(json.loads(args.worker))))
        return
    if args.quick:
        args.steps_per_epoch, args.repeats = 4_000, 1
    load_before = os.getloadavg()[0]
    chosen = [v for v in VARIANTS if v in args.variants or v == "mcrpo"]
    variants = chosen + ([v + BASE for v in chosen] if args.base else [])
    results: dict[str, dict[str, list[dict]]] = {env: {v: [] for v in variants} for env in ENVS}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"": ROOT}
        if args.base:
            trees[BASE] = Path(tmp) / "base"
            subprocess.run(["git", "worktree", "add", "-f", "--detach", str(trees[BASE]),
                            args.base], cwd=ROOT, check=True, capture_output=True)
        try:
            for repeat in range(args.repeats):
                for env in ENVS:
                    turn = repeat % len(variants)  # no variant always runs first or last
                    for name in variants[turn:] + variants[:turn]:
                        variant = name.removesuffix(BASE)
                        work = Path(tmp) / f"{env}-{name}-{repeat}"
                        spec = {"env": env, "variant": variant, "envs": args.envs,
                                "steps": args.epochs * args.steps_per_epoch,
                                "steps_per_epoch": args.steps_per_epoch, "work": str(work)}
                        results[env][name].append(_run(spec, trees[name[len(variant):]]))
                        last = results[env][name][-1]
                        print(f"{env:16s} {name:18s} "
                              f"{last['env_steps'] / last['wall']:8,.0f} env-steps/s", flush=True)
        finally:
            if args.base:
                subprocess.run(["git", "worktree", "remove", "--force", str(trees[BASE])],
                               cwd=ROOT, check=False, capture_output=True)
    report = _report(args, results, (load_before, os.getloadavg()[0]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    emit(report, args.out)  # the notes written by hand stay
    # every repeat's measurements, so runs can be pooled or re-read later
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    print(report)


if __name__ == "__main__":
    main()
