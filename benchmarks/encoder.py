"""Encoder training throughput: windows drawn from the store against the same model fed in-memory.

    costar-collect datasets/point-goal.toml                 # once: the store to read from
    python benchmarks/encoder.py                             # writes benchmarks/results/encoder.md
    python benchmarks/encoder.py --store datasets/point-goal --steps 30 --repeats 5

Both variants run ``contrastive_step`` on the same model (default ``EncoderConfig``, k = 64) with
batches of the same shape (``groups`` × N tasks × 2 windows, N = every task of the store):
(a) **store-fed**: every step draws a fresh batch with ``WindowSampler.sample_pairs`` from the
    store's transitions, loaded once into one contiguous tensor (the ``costar-pretrain-encoder``
    path);
(b) **in-memory**: every step reuses one batch of tensors of identical shape built beforehand
    (a clone of one sampled batch), so only the model's forward/backward/update is timed.
The ratio (a)/(b) is what the data pipeline costs. Within a repeat the variants take turns every
``--chunk`` steps, so load from other processes hits them alike; the table reports medians of the
repeats (min–max) and the median of the per-repeat ratios. The sampler alone (no model) and the
one-off load time are reported too. Peak RSS is measured per variant in a child process (the
store-fed child loads the store; the in-memory child builds random tensors of the same shapes),
because one process's high-water mark only grows.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import itertools
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from costar_data.encoder import (
    EncoderConfig,
    EvalSet,
    PretrainConfig,
    SafeTaskEncoder,
    contrastive_step,
    load,
    open_store,
    pretrain,
)
from costar_data.encoder.data import store_sampler
from costar_data.encoder.train import CHECKPOINT_NAME
from costar_data.encoder.windows import PairBatch, WindowBatch, WindowSampler

RESULTS = Path(__file__).parent / "results" / "encoder.md"
ABLATION = RESULTS.with_name("encoder-ablation.md")
TARGET = 0.9  # issue #4: store-fed >= 0.9 x in-memory
WARMUP_STEPS = 3
CHILD_STEPS = 5


def _peak_rss_mib() -> float:
    """This process's RSS high-water mark. ``ru_maxrss`` survives ``exec`` on Linux (a child
    would report its parent's peak), so the kernel's per-address-space VmHWM comes first."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _load(store: str, seed: int) -> tuple[WindowSampler, float]:
    started = time.perf_counter()
    _, sampler = store_sampler(open_store(store), EncoderConfig().window, 0.25, seed)
    return sampler, time.perf_counter() - started


def _clone(w: WindowBatch) -> WindowBatch:
    return WindowBatch(**{name: t.clone() for name, t in vars(w).items()})


def _random_batch(groups: int, n: int, features: int) -> PairBatch:
    """In-memory windows of the store-fed batches' shapes and dtypes (values do not matter)."""
    k = EncoderConfig().window

    def one() -> WindowBatch:
        index = torch.zeros(groups, n, dtype=torch.int64)
        return WindowBatch(torch.randn(groups, n, k, features),
                           torch.ones(groups, n, k, dtype=torch.bool), index, index, index, index,
                           index)

    return PairBatch(one(), one())


def _model(obs_dim: int, act_dim: int, seed: int) -> tuple[SafeTaskEncoder, torch.optim.Optimizer]:
    torch.manual_seed(seed)
    model = SafeTaskEncoder(EncoderConfig(), obs_dim, act_dim)
    return model, torch.optim.AdamW(model.parameters(), lr=1e-3)


def _run(steps: int, model: SafeTaskEncoder, optimizer: torch.optim.Optimizer,
         next_batch: Callable[[], PairBatch]) -> float:
    started = time.perf_counter()
    for _ in range(steps):
        contrastive_step(model, optimizer, next_batch())
    return time.perf_counter() - started


def _child(args: argparse.Namespace) -> None:
    """One variant alone, for its peak RSS: what it holds, plus a few training steps."""
    if args.child == "store":
        sampler, _ = _load(args.store, args.seed)
        dims = (sampler.obs_dim, sampler.act_dim)
        next_batch = functools.partial(sampler.sample_pairs, args.groups, sampler.n_labels)
    else:
        dims = (args.obs_dim, args.act_dim)
        batch = _random_batch(args.groups, args.tasks, _model(*dims, args.seed)[0].features)
        next_batch = itertools.repeat(batch).__next__
    model, optimizer = _model(*dims, args.seed)
    _run(CHILD_STEPS, model, optimizer, next_batch)
    print(json.dumps({"peak_rss_mib": _peak_rss_mib()}))


def _child_rss(args: argparse.Namespace, variant: str, sampler: WindowSampler) -> float:
    command = [sys.executable, __file__, "throughput", "--store", args.store,
               "--groups", str(args.groups), "--seed", str(args.seed), "--child", variant,
               "--tasks", str(sampler.n_labels), "--obs-dim", str(sampler.obs_dim),
               "--act-dim", str(sampler.act_dim)]
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    return float(json.loads(done.stdout.strip().splitlines()[-1])["peak_rss_mib"])


def _spread(values: list[float]) -> str:
    return f"{statistics.median(values):,.1f} ({min(values):,.1f}–{max(values):,.1f})"


def throughput(args: argparse.Namespace) -> None:
    """Store-fed vs in-memory steps/s, the sampler alone, load time and peak RSS."""
    load_before = os.getloadavg()[0]
    sampler, load_s = _load(args.store, args.seed)
    n = sampler.n_labels
    windows_per_step = 2 * n * args.groups
    drawn = sampler.sample_pairs(args.groups, n)
    fixed = PairBatch(_clone(drawn.anchor), _clone(drawn.positive))
    variants: dict[str, Callable[[], PairBatch]] = {
        "store": functools.partial(sampler.sample_pairs, args.groups, n),
        "memory": itertools.repeat(fixed).__next__,
    }
    models = {name: _model(sampler.obs_dim, sampler.act_dim, args.seed) for name in variants}
    for name, source in variants.items():
        _run(WARMUP_STEPS, *models[name], source)

    rates: dict[str, list[float]] = {name: [] for name in variants}
    sampler_rates: list[float] = []
    for _ in range(args.repeats):
        elapsed = dict.fromkeys(variants, 0.0)
        for _ in range(0, args.steps, args.chunk):
            for name, source in variants.items():
                elapsed[name] += _run(args.chunk, *models[name], source)
        for name in variants:
            rates[name].append(args.steps / elapsed[name])
        started = time.perf_counter()
        for _ in range(args.steps):
            sampler.sample_pairs(args.groups, n)
        sampler_rates.append(args.steps * windows_per_step / (time.perf_counter() - started))
    paired = [s / m for s, m in zip(rates["store"], rates["memory"], strict=True)]
    ratio = statistics.median(rates["store"]) / statistics.median(rates["memory"])
    rss = {name: _child_rss(args, name, sampler) for name in variants}
    load_after = os.getloadavg()[0]
    tokens_mib = sampler.steps("train") + sampler.steps("heldout")
    tokens_mib *= sampler.layout.dim * 4 / 2**20

    command = "python benchmarks/encoder.py throughput" + "".join(
        f" --{flag} {getattr(args, flag)}" for flag in ("store", "steps", "repeats", "groups")
    )
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    model = EncoderConfig()
    lines = [
        "# Encoder training throughput: store-fed vs in-memory",
        "",
        f"Command: `{command}`  ",
        f"Run: {args.steps} steps × {args.repeats} repeats per variant, variants taking turns "
        f"every {args.chunk} steps, {now}; 1-min load average {load_before:.2f} before, "
        f"{load_after:.2f} after  ",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared "
        f"with other work), torch {torch.__version__} with {torch.get_num_threads()} threads, "
        f"Python {platform.python_version()}",
        "",
        f"Store `{args.store}` (made by `costar-collect datasets/{Path(args.store).name}.toml "
        f"--store {args.store}`): {n} tasks, {sampler.steps('train'):,} training + "
        f"{sampler.steps('heldout'):,} held-out transitions, obs {sampler.obs_dim}, act "
        f"{sampler.act_dim} ({sampler.layout.kind} token of {sampler.layout.dim}); loaded and "
        f"normalised once in {load_s:.2f} s into {tokens_mib:.1f} MiB of tokens.",
        f"Model: default `EncoderConfig` (transformer + residual, k = {model.window}, width "
        f"{model.width}, {model.heads} heads, {model.layers} layer(s)); "
        f"batch {args.groups} groups × {n} tasks × 2 = {windows_per_step} windows of 64 "
        f"transitions per step.",
        "",
        "| variant | steps/s | windows/s | peak RSS (MiB) |",
        "|---|---|---|---|",
        f"| store-fed | {_spread(rates['store'])} | "
        f"{statistics.median(rates['store']) * windows_per_step:,.0f} | {rss['store']:.0f} |",
        f"| in-memory | {_spread(rates['memory'])} | "
        f"{statistics.median(rates['memory']) * windows_per_step:,.0f} | {rss['memory']:.0f} |",
        f"| sampler alone (no model) | – | {statistics.median(sampler_rates):,.0f} | – |",
        "",
        "Peak RSS is each variant's own child process (torch, the model, one step's autograd "
        "graph; the store-fed child also holds the loaded tokens and, while loading, the "
        "store's arrays).",
        "",
        f"Store-fed / in-memory: **{ratio:.3f}** (median of per-repeat ratios "
        f"{statistics.median(paired):.3f}); target ≥ {TARGET}: "
        f"{'met' if min(ratio, statistics.median(paired)) >= TARGET else 'not met'}.",
        "",
    ]
    _write(args.out or RESULTS, lines)


def _write(path: Path, lines: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    print("\n".join(lines))


# --- ablation ------------------------------------------------------------------------------------

# Variant name -> (EncoderConfig overrides, costar-pretrain-encoder flags, run directory stem).
VARIANTS: dict[str, tuple[dict[str, object], str, str]] = {
    "transformer + residual": ({}, "", "transformer"),
    "mlp": ({"arch": "mlp"}, " --arch mlp", "mlp"),
    "no residual": ({"residual": False}, " --no-residual", "no-residual"),
}
ACCURACY_TARGET, MI_TARGET, MULTI_TARGET = 0.95, 0.8, 2.0  # issue #4's targets


def _mean_sd(values: list[float], digits: int = 3) -> str:
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.mean(values):.{digits}f} ± {sd:.{digits}f}"


def _store_section(store: str, args: argparse.Namespace,
                   results: dict[str, list[dict[str, Any]]]) -> list[str]:
    """One store's table, from the metrics each run saved in its checkpoint."""
    tasks = open_store(store).tasks()
    schedules = sorted({task.schedule for task in tasks})
    tau_only = len(schedules) == 1
    first = next(iter(results.values()))[0]
    chance, log_n = first["chance"], first["heldout_log_n"]
    ceiling = statistics.mean(_ambiguity_ceiling(store, seed, args) for seed in args.seeds)
    lines = [
        f"## `{Path(store).name}`: {len(tasks)} {tasks[0].env} tasks, schedules "
        f"{', '.join(schedules)}",
        "",
        f"Held-out: {first['heldout_windows']} windows ({args.eval_windows} per task) from "
        f"{first['heldout_episodes']} held-out episodes ({first['train_episodes']} for "
        f"training); chance {chance:.3f}; log N = {log_n:.3f}. "
        + ("Tasks differ only by τ, so no window is ambiguous; targets: accuracy ≥ "
           f"{ACCURACY_TARGET} and MI bound ≥ {MI_TARGET}·log N = {MI_TARGET * log_n:.2f}."
           if tau_only else
           f"Target: accuracy ≥ {MULTI_TARGET} × chance = {MULTI_TARGET * chance:.3f}. "
           "*Ambiguous* windows coincide with another task (same τ, same cost function over "
           "the window's span); *compatible* counts a prediction of any task the window "
           "coincides with as right. An encoder that read every window's cost function and τ "
           "perfectly but guessed uniformly among the tasks it coincides with would score "
           f"{ceiling:.3f} (the mean of 1 / #coinciding tasks over the held-out windows)."),
        "",
        "| variant | held-out accuracy | per seed | MI bound (held-out) | train MI bound "
        "| ambiguous | accuracy, unambiguous | accuracy, compatible | target met | s/run |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in results.items():
        accuracy = [r["heldout_accuracy"] for r in runs]
        mi = [r["heldout_mi_bound"] for r in runs]
        if tau_only:
            met = sum(a >= ACCURACY_TARGET and m >= MI_TARGET * log_n
                      for a, m in zip(accuracy, mi, strict=True))
        else:
            met = sum(a >= MULTI_TARGET * chance for a in accuracy)
        unambiguous = [r["heldout_accuracy_unambiguous"] for r in runs]
        lines.append(
            f"| {name} | {_mean_sd(accuracy)} | {', '.join(f'{a:.3f}' for a in accuracy)} "
            f"| {_mean_sd(mi, 2)} | {_mean_sd([r['train_mi_bound'] for r in runs], 2)} "
            f"| {statistics.mean(r['ambiguous_windows'] for r in runs):.0f} / "
            f"{first['heldout_windows']} "
            f"| {'–' if any(map(math.isnan, unambiguous)) else _mean_sd(unambiguous)} "
            f"| {_mean_sd([r['heldout_accuracy_compatible'] for r in runs])} "
            f"| {met}/{len(runs)} seeds "
            f"| {statistics.median(r['elapsed_s'] for r in runs):.0f} |"
        )
    seeds = " ".join(map(str, args.seeds))
    flags = f" --steps {args.steps} --eval-windows {args.eval_windows}"
    lines += ["", "The same runs from the command line:", "", "```"]
    lines += [f"for seed in {seeds}; do costar-pretrain-encoder --store {store}{flags}{flag} "
              f"--seed $seed --out {_run_dir(args, store, stem, '$seed')}; done"
              for name, (_, flag, stem) in VARIANTS.items() if name in results]
    lines += ["```", ""]
    return lines


def _ambiguity_ceiling(store: str, seed: int, args: argparse.Namespace) -> float:
    """Mean 1 / #coinciding tasks over the held-out windows that run ``seed`` evaluated on."""
    config = PretrainConfig(store=store, seed=seed, eval_windows=args.eval_windows)
    tasks, sampler = store_sampler(open_store(store), EncoderConfig().window,
                                   config.heldout_fraction, seed)
    eval_set = EvalSet.draw(sampler, tasks, config.prototype_windows, config.eval_windows, seed)
    return float((1.0 / eval_set.compatible.sum(axis=1)).mean())


def _run_dir(args: argparse.Namespace, store: str, stem: str, seed: object) -> Path:
    return Path(args.runs) / Path(store).name / f"{stem}-s{seed}"


def _run_metrics(config: PretrainConfig, model: EncoderConfig) -> dict[str, Any]:
    """Train, or reuse a finished run of exactly this configuration (the ablation resumes)."""
    checkpoint = Path(config.out) / CHECKPOINT_NAME
    if checkpoint.exists():
        done = load(checkpoint)
        if done.config == model and done.metadata["metrics"]["pretrain_config"] == asdict(config):
            return done.metadata["metrics"]
    result = pretrain(config, model, progress=False)
    print(f"[{config.out}] {result.summary}", flush=True)
    return result.metrics


def ablation(args: argparse.Namespace) -> None:
    """Transformer + residual vs MLP vs no residual, every store × seed; rewrites the markdown
    after each store, so a long run leaves its finished part."""
    load_before = os.getloadavg()[0]
    markdown = args.out or ABLATION
    plot_root = markdown.with_suffix("")  # encoder-ablation.md -> encoder-ablation/
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = [
        "# Encoder ablation: transformer + residual vs --arch mlp vs --no-residual",
        "",
        f"Command: `python benchmarks/encoder.py ablation --stores {' '.join(args.stores)} "
        f"--steps {args.steps} --seeds {' '.join(map(str, args.seeds))} --eval-windows "
        f"{args.eval_windows} --variants {' '.join(args.variants)}"
        + (f" --out {args.out}" if args.out else "") + "`  ",
        f"Table written {now} (1-min load average then {load_before:.2f}); finished runs found "
        f"under `{args.runs}` are reused, not retrained. {os.cpu_count()} cores shared with "
        f"other work; torch {torch.__version__}. Wall times (s/run, median of seeds) are each "
        "run's own and as noisy as that sharing made them (the same run took 50-750 s).  ",
        "Stores: collected from the shipped recipes with `costar-collect datasets/<name>.toml "
        "--store runs/datasets/<name>` (seeded, so a recipe always gives the same episodes).",
        "",
        "Every run uses the default `EncoderConfig` except for the ablated part, and the "
        "`PretrainConfig` defaults except for steps, seed and eval windows. Held-out accuracy: "
        "nearest task prototype (mean unit z of 64 training windows per task) for windows of "
        "held-out episodes; MI bound: log N − InfoNCE loss on held-out pairs over all N tasks; "
        "mean ± sd over seeds; *target met* counts the seeds that meet the issue's target. "
        f"Training curves and the PCA of held-out z of seed {args.seeds[0]} of the first "
        f"variant are in `{plot_root.name}/<store>/` next to this file.",
        "",
    ]
    sections: list[str] = []
    for store in args.stores:
        chosen = {name: v for name, v in VARIANTS.items() if v[2] in args.variants}
        results: dict[str, list[dict[str, Any]]] = {name: [] for name in chosen}
        for name, (overrides, _, stem) in chosen.items():
            for seed in args.seeds:
                config = PretrainConfig(store=store, out=str(_run_dir(args, store, stem, seed)),
                                        steps=args.steps, seed=seed,
                                        eval_windows=args.eval_windows)
                results[name].append(_run_metrics(config, EncoderConfig(**overrides)))
        plots = plot_root / Path(store).name
        plots.mkdir(parents=True, exist_ok=True)
        for plot in ("curves.png", "z_pca.png"):
            stem = next(iter(chosen.values()))[2]
            shutil.copy(_run_dir(args, store, stem, args.seeds[0]) / plot, plots / plot)
        sections += _store_section(store, args, results)
        _write(markdown, [*head, *sections])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command")
    bench = commands.add_parser("throughput", help="store-fed vs in-memory (the default)")
    bench.add_argument("--store", default="datasets/point-goal", help="store to read windows from")
    bench.add_argument("--steps", type=int, default=20, help="timed steps per variant per repeat")
    bench.add_argument("--repeats", type=int, default=3, help="repeats (medians are reported)")
    bench.add_argument("--chunk", type=int, default=5, help="steps before the variants swap")
    bench.add_argument("--groups", type=int, default=PretrainConfig().groups,
                       help="InfoNCE problems per batch (default: the trainer's)")
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--out", type=Path, help=f"markdown results file (default {RESULTS})")
    bench.add_argument("--child", choices=("store", "memory"), help=argparse.SUPPRESS)
    bench.add_argument("--tasks", type=int, help=argparse.SUPPRESS)
    bench.add_argument("--obs-dim", type=int, help=argparse.SUPPRESS)
    bench.add_argument("--act-dim", type=int, help=argparse.SUPPRESS)
    abl = commands.add_parser("ablation", help="transformer + residual vs mlp vs no residual")
    abl.add_argument("--stores", nargs="+", required=True, help="stores to pretrain on")
    abl.add_argument("--steps", type=int, default=600, help="pretraining steps per run")
    abl.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds per variant")
    abl.add_argument("--eval-windows", type=int, default=128, help="held-out windows per task")
    abl.add_argument("--variants", nargs="+", default=[v[2] for v in VARIANTS.values()],
                     choices=[v[2] for v in VARIANTS.values()], help="variants to run")
    abl.add_argument("--runs", default="runs/encoder-ablation", help="where runs write outputs")
    abl.add_argument("--out", type=Path, help=f"markdown results file (default {ABLATION})")
    argv = sys.argv[1:]
    args = parser.parse_args(argv if argv[:1] in (["throughput"], ["ablation"], ["-h"], ["--help"])
                             else ["throughput", *argv])
    if args.command == "ablation":
        ablation(args)
    elif args.steps % args.chunk:
        parser.error(f"--steps {args.steps} must be a multiple of --chunk {args.chunk}")
    elif args.child:
        _child(args)
    else:
        throughput(args)


if __name__ == "__main__":
    main()
