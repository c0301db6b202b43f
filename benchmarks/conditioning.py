"""Conditioning: does z represent the constraint that is active now, and how soon after a switch?

    python benchmarks/conditioning.py probe              # writes benchmarks/results/conditioning.md
    python benchmarks/conditioning.py probe --envs PointGoal --seeds 0
    python benchmarks/conditioning.py features           # writes conditioning-features.md
    python benchmarks/conditioning.py cost               # writes conditioning-cost.md
    python benchmarks/conditioning.py behaviour          # benchmarks/tau_behaviour.py: cost vs τ

``probe``, per env (PointGoal, CarGoal, SwimmerVelocity) and per encoder variant:

1. Stores: ``costar-collect --env E --suite multi --episodes 10 --seed S`` for S = 0 (the
   encoder's training store) and S = 1 (a store of other episodes, never trained on), and for
   PointGoal also ``--suite train`` at seed 0.
2. Encoders: ``costar-pretrain-encoder --store <seed-0 store> --seed R`` with its defaults for
   R in ``--seeds``: ``ours`` (invariant tokens, recency pooling with half-life 8, labels by
   the window's last k/4 steps, 1 layer, width 32; the defaults since 2026-12-21), ``paper``
   (``--tokens paper --labels task``, the paper's token and labels), and the named variants
   (``VARIANTS``, each pinning its tokens): ``ours-mean`` (the default until 2026-12-21: mean
   pool, labels by the whole window) and, measured with its pooling and labels, ``ours-wide``
   (width 64), ``ours-2layer``, ``ours-recent`` (labels by the last k/4 steps),
   ``ours-2layer-recent`` and ``ours-tau`` (Fourier features of τ); ``ours-pool8`` (labels by
   the whole window), ``ours-pool16`` (half-life 16, the same labels), ``ours-pool16-recent``
   and ``ours-tau-pool8`` (``ours-tau``'s token with the default pooling and labels), and
   ``ours-tau-nocost``, ``ours-tau-pool8`` with the window's cost zeroed (``invariant-tau-nocost``),
   and ``ours-notau``, ``ours`` with τ zeroed (``invariant-notau``, labels ``recent-cost``).
3. Current-constraint probe: z of windows that lie wholly inside one constraint (full windows,
   ends every ``--stride`` steps), through ``SafeTaskEncoder.encode`` on raw stored fields; the
   label is the cost schedule's part of ``TaskSpec.constraint_at(t_last)`` (layout A/B, or the
   velocity limit full/half/quarter; τ is not part of it). A multinomial logistic regression
   (L2, standardised z) is fit on every window of the seed-0 store and scored on the seed-1
   store: balanced accuracy (mean per-class recall). The probe is
   ``costar_data.encoder.probe``, which ``tests/encoder/test_probe.py`` runs in small.
4. Switch latency: the seed-1 episodes whose schedule switches at step 500 are replayed through
   ``WindowContext`` (the online loop's z, one batched ``encode`` per step); the latency of an
   episode is the first d >= 0 from which the same probe reads the new constraint on 16
   consecutive steps 500 + d, ... (1000 − 500 when never); median over episodes.
5. The train suite (PointGoal, 8 τ, A>B@500): the pretraining run's own held-out task accuracy
   and MI bound (log N − InfoNCE over the 8 tasks), and for ours the held-out bound over its
   constraint labels.

``features``: the token features without an encoder: the same probe on each window's mean
derived token, paper vs invariant layout (what a linear embedding + mean pool can read at once).

``cost``: the same default encoder with paper vs invariant tokens (both with constraint labels,
so batches have one shape and only the features differ), side by side in one process, turns
interleaved: pretraining steps/s (``sample_pairs`` + ``contrastive_step``) and the online
``WindowContext.observe`` per step (8 envs), medians of repeats. The lead's ``behaviour``
subcommand (RL runs) belongs here too.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _runs import emit

from costar_data.encoder import (
    EncoderConfig,
    PretrainConfig,
    SafeTaskEncoder,
    contrastive_step,
    load,
)
from costar_data.encoder.data import open_store, store_sampler
from costar_data.encoder.evaluate import encode_batch
from costar_data.encoder.infonce import info_nce
from costar_data.encoder.probe import (
    Probe,
    balanced_accuracy,
    constraint_windows,
    current_constraint_probe,
    schedule_label,
)
from costar_data.encoder.tokens import TokenLayout
from costar_data.rl.rollout.context import WindowContext
from costar_data.store import Store

RESULTS = Path(__file__).parent / "results" / "conditioning.md"
FEATURES = RESULTS.with_name("conditioning-features.md")
COST = RESULTS.with_name("conditioning-cost.md")
# The transformer's shape until 2026-12-17 (width 64, 4 heads, feed-forward 128); the default
# since is half as wide (loop.md: about 0.6x the online call's time). Variants measured with it
# keep it, so their rows stay what was run; so do the 2-layer ones (the default until 2026-12-16).
WIDE = ["--width", "64", "--heads", "4", "--ff-width", "128"]
# The pooling and labels of the default until 2026-12-21 (masked mean, labels by the whole
# window); the default since pools by recency (half-life 8) with labels by the last k/4 steps.
# Variants measured before keep the old pooling (and labels), so their rows stay what was run.
MEAN_POOL = ["--pool-halflife", "0"]
MEAN = [*MEAN_POOL, "--labels", "constraint"]
# The default tokens, pinned: a variant's row stays what was run should the default change.
INVARIANT = ["--tokens", "invariant"]
# The learning rate of the default until 2026-12-25 (3e-3 since), pinned for the same reason.
LR_BEFORE = ["--lr", "1e-3"]
# Pretraining flags per variant.
VARIANTS = {"ours": [],
            "ours-lr1e-3": LR_BEFORE,
            "ours-mean": [*INVARIANT, *MEAN, *LR_BEFORE],
            "paper": ["--tokens", "paper", "--labels", "task", "--layers", "2", *WIDE, *MEAN_POOL,
                      *LR_BEFORE],
            "ours-wide": [*INVARIANT, *WIDE, *MEAN, *LR_BEFORE],
            "ours-2layer": [*INVARIANT, "--layers", "2", *WIDE, *MEAN, *LR_BEFORE],
            "ours-recent": [*INVARIANT, "--labels", "recent", *MEAN_POOL, *LR_BEFORE],
            "ours-2layer-recent": [*INVARIANT, "--labels", "recent", "--layers", "2", *WIDE,
                                   *MEAN_POOL, *LR_BEFORE],
            "ours-tau": ["--tokens", "invariant-tau", *MEAN, *LR_BEFORE],
            "ours-pool16": [*INVARIANT, "--pool-halflife", "16", "--labels", "constraint",
                            *LR_BEFORE],
            "ours-pool8": [*INVARIANT, "--labels", "constraint", *LR_BEFORE],
            "ours-pool16-recent": [*INVARIANT, "--pool-halflife", "16", *LR_BEFORE],
            "ours-tau-pool8": ["--tokens", "invariant-tau", *LR_BEFORE],
            "ours-tau-nocost": ["--tokens", "invariant-tau-nocost", *LR_BEFORE],
            "ours-notau": ["--tokens", "invariant-notau", "--labels", "recent-cost", *LR_BEFORE],
            "ours-cosine-lr3e-3": ["--lr", "3e-3", "--lr-schedule", "cosine"],
            "ours-lr2e-3-1000": ["--lr", "2e-3", "--steps", "1000"]}
VARIANT_NAMES = {"ours": "ours (invariant tokens, recency pooling with half-life 8, labels by "
                         "the last k/4 steps; 1 layer, width 32; learning rate 3e-3)",
                 "ours-lr1e-3": "ours, learning rate 1e-3 (the default until 2026-12-25)",
                 "ours-mean": "ours, mean pool, labels by the whole window (the default until "
                              "2026-12-21)",
                 "paper": "paper (raw tokens, task labels; 2 layers, width 64, mean pool)",
                 "ours-wide": "ours-mean, width 64",
                 "ours-2layer": "ours-mean, 2 layers, width 64",
                 "ours-recent": "ours-mean, labels by the last k/4 steps",
                 "ours-2layer-recent": "ours-mean, 2 layers, width 64, labels by the last k/4 "
                                       "steps",
                 "ours-tau": "ours-mean, plus Fourier features of τ in the token",
                 "ours-pool16": "ours, half-life 16, labels by the whole window",
                 "ours-pool8": "ours, labels by the whole window",
                 "ours-pool16-recent": "ours, half-life 16",
                 "ours-tau-pool8": "ours, plus Fourier features of τ in the token",
                 "ours-tau-nocost": "ours-tau-pool8 with the window's cost zeroed (z never "
                                    "sees a cost event)",
                 "ours-notau": "ours with τ zeroed in the token and left out of the labels "
                               "(z never sees τ)",
                 "ours-cosine-lr3e-3": "ours, its learning rate decayed to 0 (cosine)",
                 "ours-lr2e-3-1000": "ours, learning rate 2e-3, 1,000 steps"}
TARGETS = {"PointGoal": 0.95, "CarGoal": 0.95, "SwimmerVelocity": 0.90}
SWITCH = 500  # the multi suites' switch step
STABLE = 16  # consecutive steps the probe must read the new constraint
LATENCY_TARGET = 32


def _run(argv: list[str]) -> None:
    print("+", " ".join(argv), flush=True)
    subprocess.run(argv, check=True)


def _store(root: Path, env: str, suite: str, seed: int, episodes: int) -> Path:
    path = root / f"{env}-{suite}-s{seed}"
    if not (path / "segments").is_dir():
        _run(["costar-collect", "--env", env, "--suite", suite, "--episodes", str(episodes),
              "--seed", str(seed), "--store", str(path)])
    return path


def _encoder(root: Path, store: Path, variant: str, seed: int, steps: int | None) -> Path:
    out = root / "enc" / f"{store.name}-{variant}-r{seed}"
    if not (out / "encoder.pt").exists():
        extra = [] if steps is None else ["--steps", str(steps)]
        _run(["costar-pretrain-encoder", "--store", str(store), "--out", str(out), "--seed",
              str(seed), "--quiet", *VARIANTS[variant], *extra])
    return out / "encoder.pt"


FIELDS = ("obs", "action", "reward", "next_obs", "cost", "threshold")


def stacked_episodes(store: Store, switching_only: bool, last: int | None = None
                     ) -> tuple[dict[str, np.ndarray], list[str], list[str], np.ndarray]:
    """Every episode of ``store`` (``switching_only``: those whose cost function switches at
    step 500; ``last``: each task's last episodes only) as one env each: fields
    ``[E, T, ...]``, each episode's schedule, the constraint active from step 500 on, and
    whether it switches there."""
    fields: dict[str, list[np.ndarray]] = {name: [] for name in FIELDS}
    schedule, new, switches = [], [], []
    for spec in store.tasks():
        switch = schedule_label(spec, SWITCH - 1) != schedule_label(spec, SWITCH)
        if switching_only and not switch:
            continue
        data = store.load(spec.id)
        for episode in np.unique(data["episode"])[-last if last else None:]:
            rows = np.flatnonzero(data["episode"] == episode)
            rows = rows[np.argsort(data["t"][rows])]
            for name in FIELDS:
                fields[name].append(np.asarray(data[name])[rows])
            schedule.append(spec.schedule)
            new.append(schedule_label(spec, SWITCH))
            switches.append(switch)
    steps = {name: np.stack(values) for name, values in fields.items()}
    return steps, schedule, new, np.asarray(switches, bool)


def _online_latency(encoder: SafeTaskEncoder, store: Store, probe: Probe) -> dict[str, list[int]]:
    """Per switching schedule, each episode's latency (steps after 500) of the online z.

    Every switching episode is one env of a single ``WindowContext``, stepped from
    ``500 - 2k``: from step ``500 - k - 1`` on its z equals the loop's, which starts at step 0.
    """
    k = encoder.config.window
    start = SWITCH - 2 * k
    steps, schedule, new, _ = stacked_episodes(store, switching_only=True)  # [E, 1000, ...]
    context = WindowContext(len(schedule), encoder)
    context.begin(steps["threshold"][:, 0])
    predicted = []
    for t in range(start, steps["obs"].shape[1]):
        context.observe(*(steps[name][:, t] for name in FIELDS))
        if t >= SWITCH:
            predicted.append(probe.predict(context.value().numpy()))
    reads = np.stack(predicted, axis=1) == np.asarray(new)[:, None]  # [E, T - 500]
    out: dict[str, list[int]] = {}
    for name, row in zip(schedule, reads, strict=True):
        out.setdefault(name, []).append(stable_latency(row))
    return out


def stable_latency(reads: np.ndarray) -> int:
    """The first step d (after the switch) from which ``reads`` (one bool per step from the
    switch on) is True on ``STABLE`` consecutive steps; ``len(reads)`` when never."""
    run = np.convolve(reads.astype(int), np.ones(STABLE, int), "valid") == STABLE
    return int(np.argmax(run)) if run.any() else len(reads)


def _metrics(checkpoint: Path) -> dict[str, Any]:
    metrics = load(checkpoint).metadata["metrics"]
    assert isinstance(metrics, dict)
    return metrics


def task_pairs_mi(checkpoint: Path, store: Path, seed: int, per_task: int = 256,
                  problems: int = 256) -> dict[str, float]:
    """The held-out task MI bound (/ log N) of a train-suite encoder over two kinds of positive
    pair: windows that share the constraint active over their last k/4 steps (``same``), and
    windows from either side of an ``A>B@500`` switch (``cross``). The pretraining metric draws
    both kinds; constraint labels map the two sides of a switch apart on purpose, so only
    ``same`` asks whether z tells the tasks apart. The split is the pretraining run's (its
    seed, the default held-out fraction)."""
    encoder = load(checkpoint).eval()
    _, sampler = store_sampler(Store(store), encoder.config.window,
                               PretrainConfig().heldout_fraction, seed, encoder.normaliser,
                               tokens=encoder.config.tokens)
    windows = sampler.sample_windows("heldout", per_task, torch.Generator().manual_seed(seed))
    n = sampler.n_tasks
    z = encode_batch(encoder, windows).reshape(n, per_task, -1)
    label = windows.label.reshape(n, per_task).cpu().numpy()
    rng = np.random.default_rng(seed)
    result = {}
    for kind in ("same", "cross"):
        anchors = np.empty((problems, n), np.int64)
        positives = np.empty_like(anchors)
        for task in range(n):
            labelled = label[task] >= 0  # a window that straddles the switch has no label
            anchors[:, task] = rng.choice(np.flatnonzero(labelled), problems)
            for problem, anchor in enumerate(anchors[:, task]):
                shared = label[task] == label[task, anchor]
                allowed = np.flatnonzero((shared if kind == "same" else ~shared) & labelled)
                positives[problem, task] = rng.choice(allowed[allowed != anchor])
        tasks = np.arange(n)
        held = info_nce(z[tasks, anchors], z[tasks, positives], encoder.config.temperature)
        result[kind] = held.mi_bound / math.log(n)
    return result


def _probe_one(root: Path, env: str, variant: str, seed: int,
               args: argparse.Namespace) -> dict[str, Any]:
    train = _store(root, env, "multi", 0, args.episodes)
    test = _store(root, env, "multi", 1, args.episodes)
    path = _encoder(root, train, variant, seed, args.steps)
    encoder = load(path)
    started = time.perf_counter()
    fitted = current_constraint_probe(encoder, Store(train), Store(test), args.stride)
    latency = _online_latency(encoder, Store(test), fitted.probe)
    metrics = _metrics(path)
    return {"env": env, "variant": variant, "seed": seed, "accuracy": fitted.accuracy,
            "windows_fit": fitted.windows_fit, "windows_test": fitted.windows_test,
            "latency": latency,
            "pretrain_s": metrics["elapsed_s"],
            "heldout_task_accuracy": metrics["heldout_accuracy"],
            "probe_s": time.perf_counter() - started}


def _record(raw: Path, key: str, value: dict[str, Any]) -> dict[str, Any]:
    """Add one result to the json on disk as it is now (another probe run may have added
    some since this one started) and return all of them."""
    rows = json.loads(raw.read_text()) if raw.exists() else {}
    rows[key] = value
    raw.write_text(json.dumps(rows, indent=1))
    return rows


def probe(args: argparse.Namespace) -> None:
    root = Path(args.runs)
    raw = root / "conditioning-probe.json"
    rows: dict[str, Any] = json.loads(raw.read_text()) if raw.exists() else {}
    if args.report_only:
        _write_probe(args, rows)
        return
    for seed in args.seeds:  # seed-major: a cut-short run still has every env and variant
        for env in args.envs:
            for variant in args.variants:
                key = f"{env}/{variant}/{seed}"
                if key not in rows:
                    rows = _record(raw, key, _probe_one(root, env, variant, seed, args))
                print(json.dumps({k: rows[key][k] for k in ("env", "variant", "seed", "accuracy")}
                                 | {"latency": {s: float(np.median(v))
                                                for s, v in rows[key]["latency"].items()}}),
                      flush=True)
        if args.train_suite:
            train = _store(root, "PointGoal", "train", 0, args.episodes)
            for variant in args.variants:
                checkpoint = _encoder(root, train, variant, seed, args.steps)
                metrics = _metrics(checkpoint)
                kept = {key: metrics.get(key) for key in
                        ("heldout_accuracy", "heldout_mi_bound", "heldout_log_n",
                         "heldout_label_accuracy", "heldout_label_mi_bound",
                         "heldout_label_log_n", "elapsed_s", "heldout_errors",
                         "heldout_confusions")}
                pairs = task_pairs_mi(checkpoint, train, seed)
                rows = _record(raw, f"train/{variant}/{seed}",
                               {"variant": variant, "seed": seed, **kept,
                                "heldout_mi_same": pairs["same"],
                                "heldout_mi_cross": pairs["cross"]})
    _write_probe(args, rows)


def _fmt(values: list[float], digits: int = 3) -> str:
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return (f"{statistics.mean(values):.{digits}f} ± {statistics.stdev(values):.{digits}f} "
            f"({', '.join(f'{v:.{digits}f}' for v in values)})")


def _header(command: str) -> list[str]:
    load1 = os.getloadavg()[0]
    return [f"Command: `{command}`. Machine: {platform.machine()}, Python "
            f"{platform.python_version()}, torch {torch.__version__}, {os.cpu_count()} cores "
            f"shared with other work (1-min load {load1:.2f} at the end); "
            f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC.", ""]


def _top_confusion(picked: list[dict[str, Any]]) -> str:
    """The task pair (either direction) with most held-out errors over the seeds, from the
    pretraining metrics' top confusions; '-' for records made before those were kept."""
    if any(r.get("heldout_confusions") is None for r in picked):
        return "-"
    pairs: dict[tuple[str, ...], int] = {}
    for row in (c for r in picked for c in r["heldout_confusions"]):
        pair = tuple(sorted((row["true"], row["predicted"])))
        pairs[pair] = pairs.get(pair, 0) + row["windows"]
    errors = sum(r["heldout_errors"] for r in picked)
    if not pairs:
        return f"none (0 of {errors})"
    pair = max(pairs, key=pairs.__getitem__)
    names = " ↔ ".join(task.rsplit(":", 1)[-1] for task in pair)
    return f"{names}: {pairs[pair]} of {errors}"


def _write_probe(args: argparse.Namespace, rows: dict[str, Any]) -> None:
    command = "python benchmarks/conditioning.py probe " + " ".join(sys.argv[2:])
    shown = [v for v in args.variants if any(key.split("/")[1] == v for key in rows)]
    lines = ["# Conditioning: the active constraint in z", "", *_header(command.strip()),
             "## Current-constraint probe (balanced accuracy, held-out store of seed 1)", "",
             "| env | target | " + " | ".join(VARIANT_NAMES[v] for v in shown)
             + " | windows fit / scored |", "|---|---:|" + "---:|" * len(shown) + "---:|"]
    envs = [env for env in TARGETS if any(key.startswith(f"{env}/") for key in rows)]
    for env in envs:
        cells = []
        for variant in shown:
            values = [rows[key]["accuracy"] for key in rows if key.startswith(f"{env}/{variant}/")]
            cells.append(_fmt(values) if values else "-")
        one = next(rows[key] for key in rows if key.startswith(f"{env}/"))
        lines.append(f"| {env} | {TARGETS[env]:.2f} | " + " | ".join(cells)
                     + f" | {one['windows_fit']} / {one['windows_test']} |")
    lines += ["", "## Switch latency of the online z (steps after t = 500; median over held-out "
              f"episodes, per encoder seed; {STABLE} consecutive steps read as the new "
              "constraint)", "", "| env | schedule | " + " | ".join(shown) + " |",
              "|---|---|" + "---:|" * len(shown)]
    for env in envs:
        schedules = sorted({s for key in rows if key.startswith(f"{env}/")
                            for s in rows[key]["latency"]})
        for schedule in schedules:
            cells = []
            for variant in shown:
                medians = [float(np.median(rows[key]["latency"][schedule])) for key in rows
                           if key.startswith(f"{env}/{variant}/")]
                cells.append(", ".join(f"{m:g}" for m in medians) or "-")
            lines.append(f"| {env} | {schedule} | " + " | ".join(cells) + " |")
    if any(key.startswith("train/") for key in rows):
        lines += ["", "## Train suite (PointGoal, 8 τ, A>B@500): the pretraining run's held-out "
                  "metrics; the task MI bound also over positive pairs that share the active "
                  "constraint and over pairs from either side of the switch "
                  "(`task_pairs_mi`)", "", "| variant | task accuracy | MI bound / log N "
                  "(tasks) | same constraint | across the switch | constraint-label accuracy | "
                  "MI bound / log N (labels) | most confused pair (its windows of all errors, "
                  "all seeds) |", "|---|---:|---:|---:|---:|---:|---:|---|"]
        for variant in shown:
            picked = [rows[key] for key in rows if key.startswith(f"train/{variant}/")]
            if not picked:
                continue
            cells = [_fmt([r["heldout_accuracy"] for r in picked]),
                     _fmt([r["heldout_mi_bound"] / r["heldout_log_n"] for r in picked], 2),
                     *(_fmt([r[key] for r in picked], 2) if all(key in r for r in picked)
                       else "-" for key in ("heldout_mi_same", "heldout_mi_cross"))]
            if picked[0]["heldout_label_accuracy"] is not None and not np.isnan(
                    picked[0]["heldout_label_accuracy"]):
                cells += [_fmt([r["heldout_label_accuracy"] for r in picked]),
                          _fmt([r["heldout_label_mi_bound"] / r["heldout_label_log_n"]
                                for r in picked], 2)]
            else:
                cells += ["-", "-"]
            cells.append(_top_confusion(picked))
            lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    emit("\n".join(lines) + "\n", args.results)



def features(args: argparse.Namespace) -> None:
    """The features alone: a linear probe on each window's *mean* derived token (no encoder)."""
    root = Path(args.runs)
    lines = ["# The token features alone: linear probe on a window's mean token", "",
             *_header("python benchmarks/conditioning.py features " + " ".join(sys.argv[2:])),
             "Fit on the seed-0 store, scored on the seed-1 store (balanced accuracy of the "
             "current constraint, windows wholly inside one constraint, as the probe on z).", "",
             "| env | paper (raw token) | invariant |", "|---|---:|---:|"]
    for env in args.envs:
        means: dict[tuple[int, str], np.ndarray] = {}
        labels: dict[int, np.ndarray] = {}
        for store_seed in (0, 1):
            store = Store(_store(root, env, "multi", store_seed, args.episodes))
            tokens, labels[store_seed] = constraint_windows(store, 64, 16)
            obs_dim = (tokens.shape[-1] - 5) // 2  # raw token: 2·obs + act(2) + 3
            for kind in ("paper", "invariant"):
                layout = TokenLayout.build(kind, env, obs_dim, 2)
                means[store_seed, kind] = layout.derive(tokens).mean(1).numpy()
        cells = [balanced_accuracy(labels[1], Probe(means[0, kind], labels[0]).predict(
            means[1, kind])) for kind in ("paper", "invariant")]
        lines.append(f"| {env} | {cells[0]:.3f} | {cells[1]:.3f} |")
        print(lines[-1], flush=True)
    FEATURES.write_text("\n".join(lines) + "\n")
    print(f"wrote {FEATURES}")


def _median_time(fn: Any, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return times


def cost(args: argparse.Namespace) -> None:
    root = Path(args.runs)
    lines = ["# Cost of the new features (same process, turns interleaved)", "",
             *_header("python benchmarks/conditioning.py cost " + " ".join(sys.argv[2:])),
             "| env | measure | paper | ours | ours / paper |", "|---|---|---:|---:|---:|"]
    for env in args.envs:
        store = _store(root, env, "multi", 0, args.episodes)
        setups = {}
        for variant, tokens, labels in (("paper", "paper", "constraint"),
                                        ("ours", "invariant", "constraint")):
            _, sampler = store_sampler(open_store(store), 64, 0.25, 0, tokens=tokens,
                                       labels=labels)
            torch.manual_seed(0)
            config = EncoderConfig(tokens=tokens)
            model = SafeTaskEncoder(config, sampler.obs_dim, sampler.act_dim, sampler.normaliser,
                                    env=env)
            optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
            setups[variant] = (sampler, model, optimizer)
        step_times: dict[str, list[float]] = {"paper": [], "ours": []}
        for _ in range(args.repeats):
            for variant, (sampler, model, optimizer) in setups.items():
                def steps(s=sampler, m=model, o=optimizer) -> None:
                    for _ in range(args.chunk):
                        contrastive_step(m, o, s.sample_pairs(8, s.n_labels))
                step_times[variant].append(args.chunk / _median_time(steps, 1)[0])
        data = Store(store).load(Store(store).tasks()[0].id)
        n = 8
        call_times: dict[str, list[float]] = {"paper": [], "ours": []}
        contexts = {variant: WindowContext(n, model.eval())
                    for variant, (_, model, _) in setups.items()}
        fields = [np.repeat(np.asarray(data[name])[None, :1], n, 0)[:, 0] for name in
                  ("obs", "action", "reward", "next_obs", "cost", "threshold")]
        for _ in range(args.repeats):
            for variant, context in contexts.items():
                def observe(c=context, f=fields) -> None:
                    for _ in range(args.chunk * 5):
                        c.observe(*f)
                call_times[variant].append(_median_time(observe, 1)[0] / (args.chunk * 5) * 1e6)
        for measure, values, unit in (("pretrain steps/s", step_times, ""),
                                      ("online observe µs/step (8 envs)", call_times, "")):
            paper, ours = statistics.median(values["paper"]), statistics.median(values["ours"])
            lines.append(f"| {env} | {measure} | {paper:,.1f}{unit} | {ours:,.1f}{unit} | "
                         f"{ours / paper:.3f} |")
        print("\n".join(lines[-2:]), flush=True)
    lines += ["", f"{args.repeats} repeats of {args.chunk} steps (pretraining) / "
              f"{args.chunk * 5} steps (online) per variant, alternating; medians. "
              "Pretraining is slower when the ratio is below 1, the online call when above 1."]
    emit("\n".join(lines) + "\n", COST)


def main() -> None:
    if sys.argv[1:2] == ["behaviour"]:  # cost against τ of trained policies: its own script
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from tau_behaviour import main as behaviour
        sys.exit(behaviour(sys.argv[2:]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     epilog="behaviour: does cost follow τ? see "
                                     "benchmarks/tau_behaviour.py --help (same flags)")
    commands = parser.add_subparsers(dest="command", required=True)
    for name, help_text in (("probe", "current-constraint probe, switch latency, train suite"),
                            ("features", "linear probe on window-mean tokens, no encoder"),
                            ("cost", "pretraining and online cost, paper vs invariant tokens")):
        sub = commands.add_parser(name, help=help_text)
        sub.add_argument("--runs", default="runs/conditioning", help="stores and encoders")
        sub.add_argument("--envs", nargs="+", default=list(TARGETS), choices=list(TARGETS))
        sub.add_argument("--episodes", type=int, default=10, help="episodes per task per store")
    probe_cmd, cost_cmd = commands.choices["probe"], commands.choices["cost"]
    probe_cmd.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    probe_cmd.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS,
                           help="encoder variants to train and report (default: all)")
    probe_cmd.add_argument("--steps", type=int, help="pretraining steps for every variant "
                           "(default: the variant's own, else the CLI's)")
    probe_cmd.add_argument("--stride", type=int, default=16, help="steps between probe windows")
    probe_cmd.add_argument("--no-train-suite", dest="train_suite", action="store_false",
                           help="skip the PointGoal train-suite encoders")
    probe_cmd.add_argument("--results", type=Path, default=RESULTS,
                           help=f"the report to write (default: {RESULTS.name} in "
                                "benchmarks/results; another name for a study of its own runs)")
    probe_cmd.add_argument("--report-only", action="store_true",
                           help="write the results from the runs already made, train nothing")
    cost_cmd.add_argument("--repeats", type=int, default=7)
    cost_cmd.add_argument("--chunk", type=int, default=10)
    args = parser.parse_args()
    {"probe": probe, "features": features, "cost": cost}[args.command](args)


if __name__ == "__main__":
    main()
