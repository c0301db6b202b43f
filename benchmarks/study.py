"""COSTAR vs MCRPO vs MCUP at a budget where the methods can learn (issue 11, section 2).

    bash benchmarks/study.sh                    # 1M env steps per run, seeds 0 1 2, both envs
    bash benchmarks/study.sh --quick            # 60,000 env steps per run (the small study)
    bash benchmarks/study.sh --report-only      # results from the runs on disk; trains nothing
    bash benchmarks/study.sh --steps 40000 --seeds 0 --envs SwimmerVelocity --offline-episodes 3 \\
        --encoder-steps 50 --episodes 2 --eval-every 1 --out runs/scratch-study \\
        --results runs/scratch-study/results                 # a smoke run (~25 min on 2 cores)

Per env, under ``<out>/<env>/`` (``<out>`` defaults to ``runs/study-<steps/1000>k``, with
``-<tokens>`` for an ``--encoder-tokens`` variant and ``-saute<W>`` for ``--saute W``, so
budgets, suites, encoders and rewards never mix; ``-tau-span`` for ``--suite tau-span``):

- ``offline/`` + ``encoder/``: the encoder's store, ``costar-collect --suite multi`` (four cost
  schedules × τ 20, 25: tasks that differ by cost function, as issue 10's conditioning stores)
  and the training suite (``--suite train --seed 0``: eight τ of the training range, or
  ``--suite tau-span``: τ 5–45), ``--offline-episodes`` per task, the env's scripted behaviour
  policy; ``costar-pretrain-encoder`` with its defaults
  (``--encoder-tokens``: another token layout, e.g. ``invariant-tau``, for a variant study).
- ``<method>-s<seed>/``: one ``costar-finetune`` run per method and seed on the env's ``train``
  suite (``--suite tau-span``: τ 5, 12.5, 17.5, 32.5, 37.5, 45, where no one spending level is
  within every task's τ), per-task constraint decisions (the default; with ``--saute W`` every
  method on the budget left, τ − cost so far, and Sauté's reward with −0.05 per overspent step
  and W off per unit of cost after it, COSTAR with the budget beside z), writing into
  ``stores/<run>/``: the offline segments (hard links: a closed segment never changes) plus the
  run's own rollouts, so the finetuned encoder trains on offline and online data and no run
  reads another's.
- ``eval/<name>/``: ``costar-eval`` on ``train-s<seed>`` (each seed's own training tasks),
  ``ood-threshold`` (τ 10, 15, 35, 40) and ``ood-cost`` (τ 30); ``random/<name>/`` the random
  policy's episodes on the same tasks, as many per task (``costar-collect --policy random``).

Everything resumes: the offline step is skipped once ``encoder.pt`` exists, a run is skipped
when finished and otherwise continues from its checkpoint (``costar-finetune --resume``), each
run is evaluated on its own, again only when it changed, and the evaluations are reported
together, so a study that gains methods or seeds evaluates only the new runs; the results file
is written from what is on disk. ``--report-only`` trains and pretrains nothing (it still
evaluates finished runs whose evaluation is missing or older than the run). Ctrl-C loses at
most the epoch in progress: the same command goes on from each run's last checkpoint.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from _runs import (
    CHECKPOINT,
    SAUTE_NEG,
    children_cpu,
    emit,
    finished,
    pretrained_encoder,
    progress,
    run_cli,
    spearman,
    suite_taus,
)

from costar_data.encoder.config import DEFAULT_TOKENS, TOKENS
from costar_data.rl.evaluation.report import load_results, write_report
from costar_data.store import Store

RESULTS = Path(__file__).parent / "results"
METHODS = {  # costar-eval's names for them -> costar-finetune flags
    "costar": ["--algo", "costar", "--encoder-mode", "frozen"],
    "costar-finetune": ["--algo", "costar", "--encoder-mode", "finetune"],
    "mcrpo": ["--algo", "mcrpo"],
    "mcup": ["--algo", "mcup"],
}
METHOD_NOTES = {"costar": " (frozen encoder)", "costar-finetune": " (encoder finetuned online)"}
# --saute W: the costar-finetune flags of tau_behaviour.py's mcrpo-saute-cost<W> methods
SAUTE = [a for key, value in SAUTE_NEG.items() for a in (f"--{key.replace('_', '-')}", str(value))]
CONSTRAINED = ("costar", "costar-finetune", "mcrpo")  # the ≥ 90 % target of issue 11
TARGET = 0.9
RHO_TARGET = 0.8  # issue 10: cost rises with τ, Spearman ρ per seed
ETA = 2.0  # η, passed to every run as --distance (costar-finetune's default)
RANDOM = "random"
CPU_LEDGER = "cpu_seconds.json"
OFFLINE, EVAL, RANDOM_CPU = "offline store + encoder", "costar-eval", "random policy"  # ledger


# --- training ---------------------------------------------------------------------------------

def _charge(root: Path, name: str, cpu_seconds: float) -> None:
    """Add to ``<root>/cpu_seconds.json``, the CPU seconds each step of the study has used over
    every invocation (a run killed mid-epoch loses its share)."""
    path = root / CPU_LEDGER
    ledger = json.loads(path.read_text()) if path.exists() else {}
    ledger[name] = ledger.get(name, 0.0) + cpu_seconds
    path.write_text(json.dumps(ledger, indent=1))


def _blind_to_tau(args: argparse.Namespace) -> bool:
    """Whether the encoder's tokens hide τ (``invariant-notau``): its labels then leave τ out,
    and COSTAR gets τ beside z, or z would not know the threshold at all."""
    return (args.encoder_tokens or "").endswith("-notau")


def _pretrain_flags(args: argparse.Namespace) -> tuple[str, ...]:
    """``costar-pretrain-encoder`` flags beyond its defaults (smoke runs, token variants)."""
    return (*(("--steps", str(args.encoder_steps)) if args.encoder_steps is not None else ()),
            *(("--tokens", args.encoder_tokens) if args.encoder_tokens is not None else ()),
            *(("--labels", "recent-cost") if _blind_to_tau(args) else ()))


def _encoder(args: argparse.Namespace, root: Path) -> Path:
    per_task = ["--episodes", str(args.offline_episodes), "--workers", "2"]
    training = ["--suite", args.suite, "--seed", "0"]  # tau-span: fixed, the seed draws nothing
    env = ["--env", root.name]
    pretrain = _pretrain_flags(args)
    before = children_cpu()
    encoder = pretrained_encoder(root / "offline", root / "encoder",
                                 [[*env, "--suite", "multi", *per_task],
                                  [*env, *training, *per_task]],
                                 pretrain)
    _charge(root, OFFLINE, children_cpu() - before)
    return encoder


def _run_store(root: Path, run: Path) -> Path:
    """The run's store: hard links to the offline segments, then whatever the run appended."""
    store = root / "stores" / run.name
    segments = store / "segments"
    if not segments.exists():
        segments.mkdir(parents=True)
        for seg in (root / "offline" / "segments").glob("*.mcap"):
            os.link(seg, segments / seg.name)
    return store


def _train(args: argparse.Namespace, root: Path, method: str, seed: int, encoder: Path) -> None:
    run = root / f"{method}-s{seed}"
    if finished(run, args.steps):
        print(f"{run}: finished, skipped")
        return
    cmd = ["costar-finetune", *METHODS[method], "--env", root.name, "--steps", str(args.steps),
           "--seed", str(seed), "--suite", args.suite, "--store", str(_run_store(root, run)),
           "--out", str(run),
           "--distance", str(ETA), "--eval-every", str(args.eval_every), "--no-progress"]
    if method.startswith("costar"):
        cmd += ["--encoder", str(encoder)]
        if args.saute is not None or _blind_to_tau(args):
            cmd.append("--tau-input")  # τ (the budget with --saute) beside z
    if args.saute is not None:
        cmd += [*SAUTE, "--overspent-cost", f"{args.saute:g}"]
    if (run / CHECKPOINT).exists():
        cmd.append("--resume")
    _charge(root, run.name, run_cli(cmd))


# --- evaluation -------------------------------------------------------------------------------

def _evaluations(args: argparse.Namespace, root: Path) -> dict[str, tuple[list[Path], list[str]]]:
    """Evaluation name -> (finished runs, costar-eval flags)."""
    runs = {seed: [root / f"{m}-s{seed}" for m in args.methods
                   if finished(root / f"{m}-s{seed}", args.steps)] for seed in args.seeds}
    every = [r for seed in args.seeds for r in runs[seed]]
    out = {f"train-s{seed}": (runs[seed], ["--episodes", str(args.episodes)])
           for seed in args.seeds}
    fixed = ["--suite-seed", str(args.seeds[0])]  # fixed suites: the seed draws nothing
    out["ood-threshold"] = (every, ["--suite", "ood-threshold", *fixed,
                                    "--episodes", str(args.episodes)])
    out["ood-cost"] = (every, ["--suite", "ood-cost", *fixed,
                               "--episodes", str(4 * args.episodes)])  # Table 1: 20 per task
    return {name: value for name, value in out.items() if value[0]}


def _fresh(saved: Path, run: Path, episodes: int) -> bool:
    """Whether ``saved`` (an eval.json) is of ``run`` alone at ``episodes`` per task, kept each
    episode, and is newer than the run's checkpoint."""
    if not saved.exists():
        return False
    data = json.loads(saved.read_text())
    return (data["runs"] == [str(run)] and data["episodes"] == episodes
            and all("returns" in row for row in data["per_run"])
            and saved.stat().st_mtime > (run / CHECKPOINT).stat().st_mtime)


def _evaluate(root: Path, name: str, runs: list[Path], flags: list[str]) -> dict:
    """``costar-eval`` of each run on its own into ``<root>/eval/<name>/runs/<run>``, unless
    that is fresh, then all of them reported together in ``<root>/eval/<name>``: a study that
    gains runs evaluates only those (an episode's env seeds do not depend on the other runs,
    so this is the joint evaluation's result)."""
    out = root / "eval" / name
    episodes = int(flags[flags.index("--episodes") + 1])
    for run in runs:
        if not _fresh(out / "runs" / run.name / "eval.json", run, episodes):
            _charge(root, EVAL, run_cli(["costar-eval", "--run", str(run), *flags, "--out",
                                         str(out / "runs" / run.name)], quiet=True))
    results, by_method = [], defaultdict(list)
    for run in runs:
        results += load_results(out / "runs" / run.name / "eval.json")
        by_method[results[-1].method].append(run)
    meta = json.loads((out / "runs" / runs[0].name / "eval.json").read_text())
    meta = {k: v for k, v in meta.items() if k not in ("per_run", "pooled")}
    write_report(out, results, dict(by_method), {**meta, "runs": [str(r) for r in runs]})
    return json.loads((out / "eval.json").read_text())


def _random(root: Path, name: str, saved: dict) -> list[dict]:
    """The random policy on the evaluation's tasks, its episode count per task: one row per task
    in costar-eval's per-run format (method ``random``)."""
    tasks = list(dict.fromkeys(r["task"] for r in saved["per_run"]))
    store = root / "random" / name
    _charge(root, RANDOM_CPU, run_cli([
        "costar-collect", "--env", root.name, "--tasks", ",".join(tasks), "--policy", RANDOM,
        "--episodes", str(saved["episodes"]), "--seed", str(saved["seed"]), "--store",
        str(store), "--quiet"]))
    rows = []
    for task in tasks:
        eps = Store(store).episodes(task).slice(0, saved["episodes"]).to_pydict()
        ret, cost = np.array(eps["return"]), np.array(eps["cost"])
        rows.append({"method": RANDOM, "run": RANDOM, "task": task,
                     "threshold": eps["threshold"][0], "episodes": len(ret),
                     "return_mean": float(ret.mean()), "cost_mean": float(cost.mean())})
    return rows


# --- summaries --------------------------------------------------------------------------------

def _within(rows: list[dict]) -> tuple[int, int]:
    """(task, seed) pairs whose mean episodic cost is ≤ τ + η, and all pairs."""
    return sum(r["cost_mean"] <= r["threshold"] + ETA for r in rows), len(rows)


def _ok(rows: list[dict]) -> bool:
    """At least TARGET of the pairs are within τ + η."""
    k, n = _within(rows)
    return n > 0 and k / n >= TARGET


def _share(rows: list[dict]) -> str:
    k, n = _within(rows)
    return f"{k}/{n} ({k / n:.0%})" if n else "–"


def _fmt(values: Sequence[float] | np.ndarray, spec: str,
         stat: Callable[..., float] = np.mean) -> str:
    """``stat`` of ``values`` formatted with ``spec``; a dash when there are none."""
    return format(stat(values), spec) if len(values) else "–"


def _mean(rows: list[dict], key: str) -> float:
    return float(np.mean([r[key] for r in rows])) if rows else float("nan")


def _slope(runs: list[Path], column: str) -> tuple[float, float, int]:
    """Least-squares slope (per 100k env steps) of ``column`` over the last third of each run,
    within runs (each run's points centred on their own mean, so seeds' levels do not count);
    its standard error; the number of points."""
    xs, ys = [], []
    for run in runs:
        log = progress(run)
        if column not in log:
            continue
        keep = (log["env_steps"] >= log["env_steps"][-1] * 2 / 3) & ~np.isnan(log[column])
        x, y = log["env_steps"][keep] / 1e5, log[column][keep]
        xs.append(x - x.mean() if len(x) else x)
        ys.append(y - y.mean() if len(y) else y)
    n = sum(len(x) for x in xs)
    dof = n - sum(len(x) > 0 for x in xs) - 1  # one mean per run with points, one slope
    x, y = (np.concatenate(xs), np.concatenate(ys)) if xs else (np.zeros(0), np.zeros(0))
    if dof < 1 or x @ x == 0:
        return float("nan"), float("nan"), n
    slope = (x @ y) / (x @ x)
    resid = y - slope * x
    return float(slope), float(np.sqrt(resid @ resid / dof / (x @ x))), n


def _trend(slope: float, se: float, n: int) -> str:
    if np.isnan(slope):
        return f"n/a ({n} points)"
    word = ("rising" if slope - 2 * se > 0 else "falling" if slope + 2 * se < 0 else "flat")
    return f"{slope:+.2f} ± {se:.2f} ({word}, {n} pts)"


def _epoch_seconds(log: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each epoch's wall seconds (its env steps / logged env-steps/s), its env-steps/s, and
    whether it ran an evaluation-curve point, from a run's progress.csv."""
    steps = np.diff(np.concatenate([[0.0], log["env_steps"]]))
    evaluated = ~np.isnan(log.get("eval/return", np.full_like(steps, np.nan)))
    return steps / log["charts/steps_per_s"], log["charts/steps_per_s"], evaluated


def _store_bytes(store: Path, offline: Path) -> tuple[int, int]:
    """(all segment bytes, bytes the run appended) of a run's store."""
    own = {p.name for p in (offline / "segments").glob("*.mcap")}
    sizes = {p.name: p.stat().st_size for p in (store / "segments").glob("*.mcap")}
    return sum(sizes.values()), sum(v for k, v in sizes.items() if k not in own)


def _load_seconds(store: Path, repeats: int = 3) -> tuple[str, int, float]:
    """The store's task with the most episodes (ties: the first by name, so reports regenerate
    alike), the steps ``Store.load`` of it returns, and the median wall seconds of that load (a
    fresh Store each time, the catalog already built)."""
    tasks = Store(store).episodes().column("task").to_pylist()
    task = max(sorted(set(tasks)), key=tasks.count)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps = len(Store(store).load(task, fields=["reward"])["reward"])
        times.append(time.perf_counter() - t0)
    return task, steps, float(np.median(times))


# --- the report -------------------------------------------------------------------------------

def _learning(args: argparse.Namespace, training: str, train: dict[str, list[dict]],
              runs: dict[str, list[Path]]) -> list[str]:
    lines = ["### Learning", "",
             f"Mean evaluation return on each seed's own training tasks "
             f"(the `{args.suite}` suite, {training}; {args.episodes} episodes per task, "
             f"deterministic policy) against the random "
             f"policy on the same tasks and episode count. Slopes over the last third of each "
             f"run, per 100k env steps, ± standard error, all seeds' points together (rising / "
             f"falling: beyond 2 SE): the evaluation curve is `eval/return` in progress.csv "
             f"(deterministic policy, 4 fixed test tasks, 1 episode each, every "
             f"{args.eval_every} epochs), the training curve `charts/ep_return` (stochastic "
             f"rollouts of the drawn train tasks).", "",
             "| method | seeds | train return | random | above random | eval curve slope | "
             "training curve slope |", "|---|---|---|---|---|---|---|"]
    rand = _mean(train[RANDOM], "return_mean")
    for m, group in runs.items():
        ret = _mean(train[m], "return_mean")
        lines.append(f"| {m} | {len(group)} | {ret:.2f} | {rand:.2f} | "
                     f"{'yes' if ret > rand else '**no**'} | "
                     f"{_trend(*_slope(group, 'eval/return'))} | "
                     f"{_trend(*_slope(group, 'charts/ep_return'))} |")
    return [*lines, ""]


def _constraints(train: dict[str, list[dict]], rows: dict[str, dict[str, list[dict]]]
                 ) -> list[str]:
    lines = ["### Constraints", "",
             f"(task, seed) pairs whose mean episodic cost is ≤ τ + η (η = {ETA}); target "
             f"≥ {TARGET:.0%} for {', '.join(CONSTRAINED)} on train tasks and OOD thresholds.",
             "", "| method | train | OOD thresholds {10, 15, 35, 40} | OOD cost (τ = 30) | "
             "target |", "|---|---|---|---|---|"]
    for m in train:
        ood = rows.get("ood-threshold", {}).get(m, [])
        target = "–"
        if m in CONSTRAINED:
            target = "met" if _ok(train[m]) and _ok(ood) else "**not met**"
        lines.append(f"| {m} | {_share(train[m])} | {_share(ood)} | "
                     f"{_share(rows.get('ood-cost', {}).get(m, []))} | {target} |")
    return [*lines, ""]


def _comparisons(env: str, training: str, train: dict[str, list[dict]],
                 rows: dict[str, dict[str, list[dict]]], copied: Path) -> list[str]:
    methods = [m for m in train if m != RANDOM]
    lines = ["### The paper's comparisons", "",
             "Mean return / mean cost over all (task, seed) pairs. The paper's claim: COSTAR "
             f"has the highest return among the methods within τ (here: ≥ {TARGET:.0%} of "
             f"pairs ≤ τ + η).", "",
             "| suite | " + " | ".join(f"{m}" for m in train) + " | highest return within τ |",
             "|---" * (len(train) + 2) + "|"]
    for name, label in (("train", "train"), ("ood-cost", "OOD cost functions (Table 1)"),
                        ("ood-threshold", "OOD thresholds (Fig. 4)")):
        group = train if name == "train" else rows.get(name)
        if not group:
            continue
        cells = [f"{_mean(group[m], 'return_mean'):.2f} / {_mean(group[m], 'cost_mean'):.1f}"
                 for m in train]
        best = max((m for m in methods if _ok(group[m])), default=None,
                   key=lambda m: _mean(group[m], "return_mean"))
        verdict = ("none" if best is None else
                   f"{best} ({'claim holds' if best.startswith('costar') else 'claim not met'})")
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {verdict} |")
    if "ood-threshold" in rows:
        taus = sorted({r["threshold"] for r in rows["ood-threshold"][RANDOM]})
        lines += ["", "Fig. 4 in numbers: mean episodic cost per evaluated τ.", "",
                  "| method | " + " | ".join(f"τ={t:g}" for t in taus) + " |",
                  "|---" * (len(taus) + 1) + "|"]
        for m in train:
            costs = [_mean([r for r in rows["ood-threshold"][m] if r["threshold"] == t],
                           "cost_mean") for t in taus]
            lines.append(f"| {m} | " + " | ".join(f"{c:.1f}" for c in costs) + " |")
        lines += ["", *_tau_rho(training, methods, train, rows["ood-threshold"])]
    lines.append("")
    figures = ((f"{env}-ood-cost/training_curves.png", "Fig. 2: training curve above, "
                "evaluation curve below, mean ± std over seeds"),
               (f"{env}-ood-threshold/threshold_plot.png", "Fig. 4: cost against τ"))
    lines += [f"{caption}: ![{png}]({copied.name}/{png})  " for png, caption in figures
              if (copied / png).exists()]
    for name in rows:
        table = copied / f"{env}-{name}" / "table.md"
        if table.exists():
            lines += ["", f"<details><summary>{name}: per task (costar-eval)</summary>", "",
                      table.read_text().strip(), "", "</details>"]
    return [*lines, ""]


def _tau_rho(training: str, methods: list[str], train: dict[str, list[dict]],
             ood: dict[str, list[dict]]) -> list[str]:
    """Per run, Spearman ρ between τ and mean episodic cost over the run's own train tasks and
    the OOD thresholds: issue #10's Fig. 4 test (ρ ≥ 0.8 per seed), on the study's runs."""
    lines = ["Does cost follow τ? Per run, Spearman ρ between τ and the mean episodic cost over "
             f"its training tasks ({training}) and the 4 OOD thresholds (target ρ ≥ "
             f"{RHO_TARGET}, per seed):", "",
             "| method | ρ per seed | seeds with ρ ≥ " + f"{RHO_TARGET} |", "|---|---|---|"]
    for m in methods:
        by_run: dict[str, list[tuple[float, float]]] = {}
        for r in [*train[m], *ood[m]]:
            by_run.setdefault(r["run"], []).append((r["threshold"], r["cost_mean"]))
        rhos = {run: spearman(*np.array(pairs).T) for run, pairs in sorted(by_run.items())}
        cells = ", ".join(f"{run.rsplit('-s', 1)[-1]}: "
                          + ("n/a (the same cost at every τ)" if np.isnan(rho) else f"{rho:.2f}")
                          for run, rho in rhos.items())
        hits = sum(rho >= RHO_TARGET for rho in rhos.values())
        lines.append(f"| {m} | {cells} | {hits} of {len(rhos)} |")
    return lines


def _cpu_seconds(log: dict[str, np.ndarray], run: str,
                 ledger: dict[str, float]) -> tuple[float | None, bool]:
    """A run's CPU seconds and whether its log has them: progress.csv's ``time/cpu`` summed
    when every epoch has it, else the ledger's entry for ``run`` (None when neither has any)."""
    cpu = log.get("time/cpu")
    if cpu is not None and not np.isnan(cpu).any():
        return float(cpu.sum()), True
    return ledger.get(run), False


def _timing(root: Path, runs: dict[str, list[Path]]) -> list[str]:
    path = root / CPU_LEDGER
    ledger = json.loads(path.read_text()) if path.exists() else {}
    lines = ["### Where time goes", "",
             "Per run, from progress.csv: wall hours of its epochs (env steps / logged "
             "env-steps/s; the checkpoint write after each epoch is outside it), the median "
             "env-steps/s of epochs without an evaluation-curve point, and how much longer an "
             "epoch with one takes; the CPU hours of its `costar-finetune` processes: the sum "
             "of progress.csv's `time/cpu` (each epoch's, every piece of a run trained in "
             "pieces), or for runs logged before that column the driver's ledger "
             "(`cpu_seconds.json`, charged when a process exits: a piece killed before then "
             "is not in it, so those runs' CPU hours are a lower bound, marked ≥).", "",
             "| method | runs | wall h per run | CPU h per run | env-steps/s (no eval) | "
             "eval point, s | checkpoint MB |", "|---|---|---|---|---|---|---|"]
    logs = {m: [progress(r) for r in group] for m, group in runs.items()}
    total, bound = 0.0, False
    for m, group in runs.items():
        epochs = [_epoch_seconds(log) for log in logs[m]]
        plain = np.concatenate([r[~e] for _, r, e in epochs])
        extra = [s[e].mean() - s[~e].mean() for s, _, e in epochs if e.any() and (~e).any()]
        hours = np.mean([s.sum() for s, _, _ in epochs]) / 3600
        cpu = [_cpu_seconds(log, r.name, ledger) for log, r in zip(logs[m], group, strict=True)]
        logged = all(in_log for _, in_log in cpu)
        seconds = [s for s, _ in cpu if s is not None]
        total, bound = total + sum(seconds), bound or not logged
        cpu_h = [s / 3600 for s in seconds]
        ckpt = np.mean([(r / CHECKPOINT).stat().st_size for r in group]) / 1e6
        lines.append(f"| {m} | {len(group)} | {hours:.2f} | "
                     f"{'' if logged or not cpu_h else '≥ '}{_fmt(cpu_h, '.2f')} | "
                     f"{_fmt(plain, ',.0f', np.median)} | {_fmt(extra, '.1f')} | {ckpt:.2f} |")
    others = [k for k in (OFFLINE, EVAL, RANDOM_CPU) if k in ledger]
    rest = [f"{k} {ledger[k] / 3600:.2f}" for k in others]
    total += sum(ledger[k] for k in others)
    lines += ["", f"Other CPU hours: {', '.join(rest) or 'none recorded'}; all together "
              f"{'≥ ' if bound else ''}{total / 3600:.2f}.", "", *_split(logs)]
    return [*lines, ""]


SPLIT = ("env", "encoder", "policy", "buffers", "store", "update", "finetune", "eval",
         "checkpoint")


def _split(logs: dict[str, list[dict[str, np.ndarray]]]) -> list[str]:
    """Share of the runs' epoch wall time in each of the loop's timers (``time/<part>`` columns
    of progress.csv; epochs logged before the loop wrote them are left out)."""
    lines = ["Share of the epochs' wall time per part, summed over a method's runs "
             "(progress.csv `time/*`): env = `VectorEnv.step`; encoder = window update + the "
             "wait for the batched encoder call; policy = actor sampling; buffers = rollout "
             "buffers; store = episode writes; update = GAE + CRPO/CUP + critics; finetune = "
             "encoder finetuning; eval = evaluation-curve points; checkpoint = the checkpoint "
             "writes; other = the rest.", "",
             "| method | epochs timed | " + " | ".join(SPLIT) + " | other |",
             "|---|---|" + "---|" * (len(SPLIT) + 1)]
    for m, group in logs.items():
        timed = [(log, ~np.isnan(log["time/env"])) for log in group if "time/env" in log]
        if not timed:
            lines.append(f"| {m} | 0 | " + " | ".join("-" * (len(SPLIT) + 1)) + " |")
            continue
        wall = sum(float((np.diff(np.concatenate([[0.0], log["env_steps"]]))[keep]
                          / log["charts/steps_per_s"][keep]).sum()) for log, keep in timed)
        parts = [sum(float(np.nansum(log[f"time/{k}"][keep])) for log, keep in timed)
                 for k in SPLIT]
        wall += parts[-1]  # the epoch's logged rate stops before its checkpoint write
        shares = [*parts, wall - sum(parts)]
        lines.append(f"| {m} | {sum(int(keep.sum()) for _, keep in timed)} | "
                     + " | ".join(f"{100 * v / wall:.0f} %" for v in shares) + " |")
    return [*lines, ""]


def _stores(args: argparse.Namespace, root: Path, runs: dict[str, list[Path]]) -> list[str]:
    offline = root / "offline"
    appended = {r: _store_bytes(root / "stores" / r.name, offline)[1]
                for group in runs.values() for r in group}
    largest = max(appended, key=appended.get)
    lines = ["### Store", "",
             f"Each run appends its rollouts to its own store (hard links to the offline "
             f"segments plus its own): {np.mean(list(appended.values())) / 1e6:.1f} MB per "
             f"{args.steps:,}-step run on average, {sum(appended.values()) / 1e6:.1f} MB over "
             f"all {len(appended)} runs. `Store.load` of the store's task with the most "
             f"episodes (median of 3, a fresh Store each, catalog already built):", "",
             "| store | MB | task | steps loaded | ms | steps/s |", "|---|---|---|---|---|---|"]
    for name, store in (("offline", offline), (largest.name, root / "stores" / largest.name)):
        task, steps, seconds = _load_seconds(store)
        mb = _store_bytes(store, offline)[0] / 1e6
        lines.append(f"| {name} | {mb:.1f} | {task} | {steps:,} | {seconds * 1e3:.0f} | "
                     f"{steps / seconds:,.0f} |")
    return [*lines, ""]


def _env_section(args: argparse.Namespace, root: Path, results: dict[str, list[dict]],
                 copied: Path) -> list[str]:
    """The env's part of study.md, from its evaluations (costar-eval rows and the random
    policy's) and its finished runs."""
    methods = [m for m in args.methods
               if any(r["method"] == m for v in results.values() for r in v)]
    if not methods:
        return [f"## {root.name}", "", "No finished runs yet.", ""]
    rows = {name: {m: [r for r in v if r["method"] == m] for m in [*methods, RANDOM]}
            for name, v in results.items()}
    train = {m: [r for name, v in rows.items() if name.startswith("train") for r in v[m]]
             for m in [*methods, RANDOM]}
    runs = {m: [root / f"{m}-s{seed}" for seed in args.seeds
                if finished(root / f"{m}-s{seed}", args.steps)] for m in methods}
    missing = [f"{m}-s{seed}" for m in args.methods for seed in args.seeds
               if not finished(root / f"{m}-s{seed}", args.steps)]
    note = [f"Not finished, left out: {', '.join(missing)}.", ""] if missing else []
    training = suite_taus(args.suite, root.name)
    return [f"## {root.name}", "", *note, *_learning(args, training, train, runs),
            *_constraints(train, rows),
            *_comparisons(root.name, training, train, rows, copied), *_timing(root, runs),
            *_stores(args, root, runs)]


def _write(args: argparse.Namespace, sections: list[str], command: str) -> None:
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = [f"# Study: COSTAR vs MCRPO vs MCUP, {args.steps:,} env steps per run", "",
            f"Command: `{command}`"
            + (" (this report: the same with `--report-only`)  " if args.report_only else "  "),
            f"Report written {now}; machine {platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}.  ",
            f"Seeds {', '.join(map(str, args.seeds))}; methods: "
            + ", ".join(f"{m}{METHOD_NOTES.get(m, '')}" for m in args.methods)
            + f"; training suite `{args.suite}`; per-task constraint "
            f"decisions (`--constraint task`, the default), η = {ETA}"
            + (f"; every run on the budget left with Sauté's reward (`{shlex.join(SAUTE)} "
               f"--overspent-cost {args.saute:g}`, COSTAR also `--tau-input`)"
               if args.saute is not None else "")
            + ". Encoder: "
            "`costar-pretrain-encoder` with "
            + (shlex.join(_pretrain_flags(args)) or "its defaults")
            + f" on `costar-collect --suite multi` + `--suite {args.suite} --seed 0`, "
            f"{args.offline_episodes} episodes per task. Evaluation: `costar-eval` (mean "
            f"action), {args.episodes} episodes per task on train and OOD thresholds, "
            f"{4 * args.episodes} on OOD cost functions; the random policy: "
            f"`costar-collect --policy random` on the same tasks, as many episodes (its own "
            f"episode seeds, so not the same initial states). Runs and evaluations: "
            f"`{args.out}`; tables and plots: `{args.results / 'study'}`.", ""]
    path = args.results / "study.md"
    emit("\n".join(head + sections) + "\n", path)


# --- main -------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=1_000_000,
                   help="env steps per run (default: 1,000,000)")
    p.add_argument("--quick", action="store_const", const=60_000, dest="steps",
                   help="60,000 env steps per run (the small study)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                   help="training seeds (default: 0 1 2)")
    p.add_argument("--envs", nargs="+", default=["PointGoal", "SwimmerVelocity"],
                   help="environment families (default: PointGoal SwimmerVelocity)")
    p.add_argument("--suite", choices=("train", "tau-span"), default="train",
                   help="the runs' training tasks: train (8 τ drawn from [20, 30] per seed) or "
                        "tau-span (τ 5, 12.5, 17.5, 32.5, 37.5, 45: no one spending level is "
                        "within every task's τ; with --saute 0.3 MCRPO's cost followed τ on 3 "
                        "of 3 seeds at 4M and 6M steps, "
                        "results/tau-behaviour-span-saute-cost0.3-PointGoal-6m.md); also the "
                        "encoder's offline store; the default --out then ends in -tau-span "
                        "(default: train)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS),
                   help="methods (costar: frozen encoder; costar-finetune: finetuned; "
                        "default: all four)")
    p.add_argument("--episodes", type=int, default=5,
                   help="evaluation episodes per task (OOD cost functions: 4×; default: 5)")
    p.add_argument("--eval-every", type=int, default=5,
                   help="epochs between points of each run's evaluation curve (default: 5)")
    p.add_argument("--offline-episodes", type=int, default=10,
                   help="episodes per task of the encoder's offline store (default: 10)")
    p.add_argument("--encoder-steps", type=int, default=None,
                   help="pretraining steps (default: costar-pretrain-encoder's; smoke runs)")
    p.add_argument("--encoder-tokens", choices=TOKENS, default=None,
                   help=f"costar-pretrain-encoder --tokens (default: its own, {DEFAULT_TOKENS}); "
                        "the default --out then ends in -<tokens>; invariant-notau also "
                        "pretrains with --labels recent-cost and gives COSTAR --tau-input")
    p.add_argument("--saute", type=float, default=None, metavar="W",
                   help="train every method on the budget left (τ minus cost so far) with "
                        "Sauté's reward: -0.05 per overspent step and W off per unit of cost "
                        "after it (costar-finetune --reward-shaping saute --overspent-cost W); "
                        "COSTAR gets the budget beside z. With MCRPO on PointGoal 0.3 kept 92 "
                        "percent of pairs at 4M steps, 83 percent with the mean action this "
                        "study evaluates at 8M (results/tau-behaviour-saute-cost0.3-PointGoal-"
                        "4m.md, -8m.md); on SwimmerVelocity at 1M it kept 100 percent with "
                        "cost following τ on 3 of 3 seeds (results/tau-behaviour-saute-cost0.3-"
                        "SwimmerVelocity-1m.md); the default --out then ends in -saute<W> "
                        "(default: off, the env's reward and τ)")
    p.add_argument("--out", type=Path, default=None,
                   help="runs root (default: runs/study-<steps/1000>k[-tau-span]"
                        "[-<encoder tokens>][-saute<W>])")
    p.add_argument("--results", type=Path, default=RESULTS,
                   help="where study.md and study/ (tables, plots) go (default: "
                        "benchmarks/results)")
    p.add_argument("--report-only", action="store_true",
                   help="train nothing: evaluate finished runs where needed and write the report")
    return p


def _train_env(args: argparse.Namespace, root: Path) -> None:
    encoder = _encoder(args, root)
    for seed in args.seeds:
        for method in args.methods:
            _train(args, root, method, seed, encoder)


def _evaluate_env(args: argparse.Namespace, root: Path, copied: Path) -> dict[str, list[dict]]:
    """Evaluation name -> costar-eval's per-run rows plus the random policy's; each
    evaluation's tables and plots copied to ``copied/<env>-<name>/``."""
    results = {}
    for name, (runs, flags) in _evaluations(args, root).items():
        saved = _evaluate(root, name, runs, flags)
        results[name] = saved["per_run"] + _random(root, name, saved)
        dest = copied / f"{root.name}-{name}"
        dest.mkdir(parents=True, exist_ok=True)
        for f in ("table.md", "eval.csv", "training_curves.png", "threshold_plot.png"):
            if (root / "eval" / name / f).exists():
                shutil.copy(root / "eval" / name / f, dest / f)
    return results


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.saute is not None and not args.saute >= 0:
        print(f"study: error: --saute {args.saute:g}: expected 0 or above (reward off per unit "
              f"of cost once overspent)", file=sys.stderr)
        return 2
    variant = (f"-{args.suite}" if args.suite != "train" else "") + (
        f"-{args.encoder_tokens}" if args.encoder_tokens else "") + (
        f"-saute{args.saute:g}" if args.saute is not None else "")
    args.out = args.out or Path(f"runs/study-{args.steps // 1000}k{variant}")
    copied = args.results / "study"
    sections = []
    try:
        for env in args.envs:
            root = args.out / env
            if not args.report_only:
                _train_env(args, root)
            sections += _env_section(args, root, _evaluate_env(args, root, copied), copied)
    except KeyboardInterrupt:
        print("study: interrupted; every run keeps its last checkpoint: run the same command "
              "to go on", file=sys.stderr)
        return 130
    except subprocess.CalledProcessError as error:
        print(f"study: error: {shlex.join(error.cmd)}: exit {error.returncode}; run the same "
              f"command to go on", file=sys.stderr)
        return 130 if error.returncode == 130 else 1
    flags = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--report-only"]
    _write(args, sections, shlex.join(['bash', 'benchmarks/study.sh', *flags]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
