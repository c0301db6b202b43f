"""Does a policy's cost follow its threshold? The paper's Fig. 4 shape, per seed.

    python benchmarks/tau_behaviour.py                       # SwimmerVelocity, 1M steps, 3 seeds
    python benchmarks/tau_behaviour.py --env PointGoal --steps 200000 --seeds 0
    python benchmarks/conditioning.py behaviour ...          # the same, as part of conditioning

For each method (``mcrpo``: CRPO on (s, τ); ``mcrpo-budget``: CRPO on (s, τ − cost so far),
``costar-finetune --threshold-input budget``; ``mcrpo-saute``: the same with Sauté's reward,
``--reward-shaping saute``; ``mcrpo-saute-neg``: the same with ``--unsafe-reward -0.05``,
for every overspent step, about 4× the mean reward per step of a trained PointGoal policy (a
return of about 13 in 1,000 steps); ``mcrpo-saute-cost0.1``: the same and
``--overspent-cost 0.1``, 0.1 reward off per unit of cost once overspent (0.3 in
``mcrpo-saute-cost0.3``; ``mcrpo-saute-rate-cost0.3``: that, on the budget per step left,
``--threshold-input budget-rate``); ``costar``: CRPO
on (s, z), frozen encoder; ``costar-saute-cost0.1``: CRPO on (s, z, τ − cost so far) with the
reward of ``mcrpo-saute-cost0.1`` (of ``mcrpo-saute-cost0.3`` in ``costar-saute-cost0.3``;
``mcup-saute-cost0.3`` and ``costar-finetune-saute-cost0.3``: CUP, and COSTAR finetuning its
encoder online, in that form);
``costar-tau``: CRPO on (s, z, τ), ``costar-finetune --tau-input``; two controls that take
one thing out of z, ``costar_data.rl.rollout.z_sources``: ``tau-other-z``, CRPO on (s, z of
another env, τ), MCRPO given an uninformative z (``costar-saute-cost0.3-other-z``: that of
``costar-saute-cost0.3``), and ``costar-held``, CRPO on (s, z held from the
episode's first full window on), a z that knows the task but not the events after it), and a
candidate, ``costar-moved``, CRPO on (s, z held and held anew where it moves farther than
``costar-finetune --z-hold-radius``, 2.0, or 2.5 in ``costar-moved-r2.5``: it follows a switch
of the cost function) and ``costar-saute-cost0.3-zdrop0.5``, ``costar-saute-cost0.3`` trained
with half its episodes on another env's z (``--z-dropout 0.5``) and evaluated on its own, and
``costar-saute-cost0.3-critic-noz``, its critics on (s, budget) alone (``--no-critic-z``), each
constraint rule (``task``: per-task decisions, the default; ``cost-first``: per-task decisions
with the step on the violating tasks' cost alone while any violates, ``RLConfig.crpo_step``;
``lagrangian``: every sample on A_r − λ_task·A_c, one multiplier per task; ``pid-lagrangian``:
the same with PID-controlled multipliers; ``pooled``: one
decision for all tasks, the ablation; ``task-kl0.02``: per-task decisions with
``RLConfig.target_kl`` 0.02, twice CRPO's trust region, a diagnostic of CUP's higher return) and
seed,
one ``costar-finetune`` run (``costar_data.rl.loop.train``) on the env's ``train`` suite (or
``--suite``), then
evaluation episodes on the training schedule at τ ∈ {10, 15, 20, 25, 30, 35, 40}
(``costar_data.rl.evaluation.evaluate.evaluate_task``, what ``costar-eval`` runs), with the
policy's mean action (``costar-eval``'s default) and with sampled actions (``--stochastic``: the
policy CRPO trains and constrains), 100 episodes per τ. Reported per run and mode: mean episodic
cost per τ, Spearman ρ between τ and that mean (target ρ ≥ 0.8 per seed) with a 90 % bootstrap
interval (``_runs.rho_interval``), the share of τ whose mean cost is within τ + η, and the mean
return; then issue #11's constraint table: the (task, seed) pairs within τ + η on each run's own
training tasks (``--train-episodes`` each) and on the grid's OOD τ 10, 15, 35, 40, and the
ratio cost(10) / cost(25). Episodic cost is heavy-tailed (std ≈ 1.4 × mean on PointGoal), so
at the 10 episodes per τ of the results before 2026-12-22 a policy whose expected cost is
exactly τ measures ρ ≥ 0.8 39 % of the time; at 50, 93 %; at 100, 99 % (``tau_measurement.py``,
``results/tau-measurement.md``).
With ``--snapshot-every N`` the runs keep a policy snapshot every N epochs, and ``--mixture F``
also evaluates each run as the uniform mixture of its snapshots of the last F of its training
(``costar-eval --mixture``): a Lagrange multiplier oscillates, and the mixture averages over its
cycle where the last policy is wherever the cycle stopped.
Runs live under ``--out`` and resume: a finished run is skipped, an unfinished one continues from
its checkpoint, and evaluations are cached next to each run, so the results file is regenerated
from what is on disk.

COSTAR needs an encoder: without ``--encoder``, the env's train suite is collected with
``costar-collect --episodes <--offline-episodes>`` (10 per task, as the conditioning stores)
into ``<out>/<env>/store`` and an encoder pretrained on it with ``costar-pretrain-encoder``'s
defaults.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from functools import partial
from pathlib import Path

import numpy as np
from _runs import (
    SAUTE_NEG,
    emit,
    finished,
    pretrained_encoder,
    progress,
    rho_interval,
    save_figure,
    spearman,
    suite_taus,
)

from costar_data.rl.config import RLConfig
from costar_data.rl.evaluation.evaluate import evaluate_mixture, evaluate_task
from costar_data.rl.loop import LoopConfig, train
from costar_data.rl.policy import load_policy, load_snapshots
from costar_data.rl.run.checkpoint import CHECKPOINT_NAME, load_checkpoint
from costar_data.tasks import (
    DEFAULT_SCHEDULE,
    SUITES,
    TaskSpec,
    resolve_tasks,
    suite,
)

RESULTS = Path(__file__).parent / "results"
TAUS = (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0)
# name → the RLConfig its runs train with
RULES = {"task": RLConfig(), "cost-first": RLConfig(crpo_step="cost-first"),
         "lagrangian": RLConfig(crpo_step="lagrangian"),
         "pid-lagrangian": RLConfig(crpo_step="pid-lagrangian"),
         "pooled": RLConfig(constraint="pooled"),
         # per-task decisions with twice the trust region: is CUP's higher return its step size?
         "task-kl0.02": RLConfig(target_kl=0.02)}
# name → the LoopConfig settings that make the method
METHODS = {"mcrpo": {"algo": "mcrpo"}, "costar": {"algo": "costar"},
           # MCRPO on the remaining budget τ − (cost so far) instead of τ (BudgetContext)
           "mcrpo-budget": {"algo": "mcrpo", "threshold_input": "budget"},
           # and with Sauté's reward: nothing for steps after the budget is overspent
           "mcrpo-saute": {"algo": "mcrpo", "threshold_input": "budget",
                           "reward_shaping": "saute"},
           # and a penalty for each overspent step, so overspending costs more than lost reward
           "mcrpo-saute-neg": {"algo": "mcrpo", **SAUTE_NEG},
           # and 0.1 reward off per unit of cost after it, so avoiding cost still pays (1
           # stopped learning: benchmarks/results/curves-saute-cost-PointGoal.md)
           "mcrpo-saute-cost0.1": {"algo": "mcrpo", **SAUTE_NEG, "overspent_cost": 0.1},
           # and 0.3: 0.1 held only until the return rose (results/…-saute-cost-PointGoal-4m.md)
           "mcrpo-saute-cost0.3": {"algo": "mcrpo", **SAUTE_NEG, "overspent_cost": 0.3},
           # and on the budget per step left (BudgetRateContext), so the OOD τ read as
           # budgets training had
           "mcrpo-saute-rate-cost0.3": {"algo": "mcrpo", **SAUTE_NEG, "overspent_cost": 0.3,
                                        "threshold_input": "budget-rate"},
           # and with each training episode's budget drawn from τ·U[0.3, 1] (--budget-low)
           "mcrpo-saute-cost0.3-budget0.3": {"algo": "mcrpo", **SAUTE_NEG, "overspent_cost": 0.3,
                                             "budget_low": 0.3},
           # and from τ·U[0.6, 1]: does a narrower draw keep the τ-following at a return?
           "mcrpo-saute-cost0.3-budget0.6": {"algo": "mcrpo", **SAUTE_NEG, "overspent_cost": 0.3,
                                             "budget_low": 0.6},
           "costar-tau": {"algo": "costar", "tau_input": True},
           # COSTAR with the budget beside z and the reward of mcrpo-saute-cost0.1
           "costar-saute-cost0.1": {"algo": "costar", "tau_input": True, **SAUTE_NEG,
                                    "overspent_cost": 0.1},
           # and of mcrpo-saute-cost0.3, the one MCRPO variant over 90 % at 4M
           "costar-saute-cost0.3": {"algo": "costar", "tau_input": True, **SAUTE_NEG,
                                    "overspent_cost": 0.3},
           # the study's other two methods in that form: CUP, and COSTAR finetuning its encoder
           "mcup-saute-cost0.3": {"algo": "mcup", **SAUTE_NEG, "overspent_cost": 0.3},
           "costar-finetune-saute-cost0.3": {"algo": "costar", "encoder_mode": "finetune",
                                             "tau_input": True, **SAUTE_NEG,
                                             "overspent_cost": 0.3},
           # diagnostic controls (costar_data.rl.rollout.z_sources): MCRPO's τ beside an
           # uninformative z (another env's), and COSTAR on a z held after the first window
           "tau-other-z": {"algo": "costar", "tau_input": True, "z_source": "other-env"},
           # costar-saute-cost0.3 on another env's z: does the budget beside z need z's content?
           "costar-saute-cost0.3-other-z": {"algo": "costar", "tau_input": True, **SAUTE_NEG,
                                            "overspent_cost": 0.3, "z_source": "other-env"},
           # and trained with half its episodes on another env's z, evaluated on its own: must
           # the policy then read the budget? (rollout.z_sources.DroppedZ)
           "costar-saute-cost0.3-zdrop0.5": {"algo": "costar", "tau_input": True, **SAUTE_NEG,
                                             "overspent_cost": 0.3, "z_dropout": 0.5},
           # and with critics on (s, budget) alone: must the cost critic then read the budget?
           "costar-saute-cost0.3-critic-noz": {"algo": "costar", "tau_input": True, **SAUTE_NEG,
                                               "overspent_cost": 0.3, "critic_z": False},
           # and with each training episode's budget drawn from τ·U[0.3, 1] (Sauté's sampled
           # budgets): a budget below the training τ is then a state training has seen
           "costar-saute-cost0.3-budget0.3": {"algo": "costar", "tau_input": True, **SAUTE_NEG,
                                              "overspent_cost": 0.3, "budget_low": 0.3},
           "costar-saute-cost0.3-budget0.6": {"algo": "costar", "tau_input": True, **SAUTE_NEG,
                                              "overspent_cost": 0.3, "budget_low": 0.6},
           "costar-held": {"algo": "costar", "z_source": "held"},
           # a candidate: held, and held anew where z moves past LoopConfig.z_hold_radius
           "costar-moved": {"algo": "costar", "z_source": "held-until-moved"},
           "costar-moved-r2.5": {"algo": "costar", "z_source": "held-until-moved",
                                 "z_hold_radius": 2.5}}
TARGET_RHO = 0.8


def _encoder(args: argparse.Namespace, root: Path) -> str:
    """The encoder COSTAR runs use: ``--encoder``, or one pretrained here with the defaults."""
    if args.encoder:
        return args.encoder
    per_task = ["--episodes", str(args.offline_episodes)]
    return str(pretrained_encoder(root / "store", root / "encoder",
                                  [["--env", args.env, "--suite", "train", *per_task]]))


def _train(args: argparse.Namespace, root: Path, algo: str, rule: str, seed: int,
           encoder: str | None) -> Path:
    run = root / f"{algo}-{rule}-s{seed}"
    if finished(run, args.steps):
        return run
    cfg = LoopConfig(store=str(root / "online-store"), encoder=encoder, **METHODS[algo],
                     env=args.env, snapshot_every=args.snapshot_every,
                     suite=args.suite, steps=args.steps, seed=seed, out=str(run),
                     resume=(run / CHECKPOINT_NAME).exists(), progress=not args.quiet,
                     rl=RULES[rule])
    train(cfg)
    return run


EVAL_SEED = 12345  # env seeds and, for sampled actions, the noise of every evaluation
MODES = {"deterministic": "tau_eval.json", "stochastic": "tau_eval_stochastic.json"}
MODE_TEXT = {"deterministic": "with the policy's mean action (deterministic, `costar-eval`'s "
                              "default)",
             "stochastic": "sampling actions (stochastic, `--stochastic`: the policy CRPO "
                           "trains and whose expected cost its constraint is about)"}


def _label(mode: str, mixture: float | None) -> str:
    """How a view of the runs is named in the tables: the mode, and the mixture if any."""
    return mode if mixture is None else f"{mode}, mixture of the last {mixture:.0%}"


def cached_evaluation(cache: Path, epoch: int, episodes: int, mode: str,
                      tasks: list[TaskSpec]) -> dict | None:
    """What ``_evaluate`` saved in ``cache``, where it is of this checkpoint epoch, episodes
    per task, mode's seeding and tasks (the same episodes would be played again), else None."""
    if not cache.exists():
        return None
    saved = json.loads(cache.read_text())
    # stochastic evaluations repeat only since their noise is seeded (EVAL_SEED)
    seeded = mode == "deterministic" or saved.get("seed") == EVAL_SEED
    per_episode = all("costs" in row for row in saved["rows"])  # for ρ's interval
    same = (saved["epoch"] == epoch and saved["episodes"] == episodes and seeded and per_episode
            and [r["task"] for r in saved["rows"]] == [t.id for t in tasks])
    return saved if same else None


def _evaluate(args: argparse.Namespace, run: Path, mode: str, mixture: float | None,
              tasks: list[TaskSpec] | None = None) -> dict:
    """Evaluation in ``mode`` of the last policy, or with ``mixture`` of the uniform mixture of
    the run's snapshots of that last fraction (``costar-eval --mixture``): per τ of the grid
    (``--episodes`` each), or with ``tasks`` on those (``--train-episodes`` each). Cached in
    ``<run>/<MODES[mode]>`` (``train_eval…`` for ``tasks``, ``…_mixture<F>.json``) for the
    checkpoint's epoch."""
    name = MODES[mode] if mixture is None else MODES[mode].replace(".json",
                                                                   f"_mixture{mixture:g}.json")
    if tasks is None:
        tasks = [TaskSpec(args.env, DEFAULT_SCHEDULE[args.env], tau) for tau in TAUS]
        episodes = args.episodes
    else:
        name, episodes = name.replace("tau_eval", "train_eval"), args.train_episodes
    cache = run / name
    epoch = load_checkpoint(run / CHECKPOINT_NAME)["epoch"]
    saved = cached_evaluation(cache, epoch, episodes, mode, tasks)
    if saved is not None:
        return saved
    play = (partial(evaluate_mixture, load_snapshots(run, mixture)) if mixture is not None
            else partial(evaluate_task, load_policy(run)))
    rows = []
    for task in tasks:
        result = play(task, episodes, args.eval_envs, seed=EVAL_SEED,
                      stochastic=mode == "stochastic")
        rows.append(result.row() | {"costs": result.costs})
    saved = {"epoch": epoch, "episodes": episodes, "seed": EVAL_SEED, "rows": rows}
    cache.write_text(json.dumps(saved, indent=1))
    return saved


def _ratio(low: float, mid: float) -> float:
    """cost(10) / cost(25); NaN where the policy spends nothing at τ = 25."""
    return float(low / mid) if mid > 0 else float("nan")


def _cell(value: float, digits: int = 2) -> str:
    """A table number, or – where there is none (NaN: not logged, or not defined)."""
    return "–" if np.isnan(value) else f"{value:.{digits}f}"


def _summary(saved: dict, distance: float) -> dict:
    rows = saved["rows"]
    tau = np.array([r["threshold"] for r in rows])
    cost = np.array([r["cost_mean"] for r in rows])
    return {"cost": cost, "rho": spearman(tau, cost),
            "rho_interval": rho_interval(tau, [r["costs"] for r in rows]),
            "within": float(np.mean(cost <= tau + distance)),
            "kept": dict(zip(tau.tolist(), (cost <= tau + distance).tolist(), strict=True)),
            "low_ratio": _ratio(cost[TAUS.index(10.0)], cost[TAUS.index(25.0)]),
            "returns": np.array([r["return_mean"] for r in rows]),
            "return": float(np.mean([r["return_mean"] for r in rows]))}


def _train_summary(saved: dict, distance: float) -> dict:
    """A run on its own training tasks: which keep τ + η, by how much each misses τ, return."""
    excess = np.array([r["cost_mean"] - r["threshold"] for r in saved["rows"]])
    return {"kept": int(np.sum(excess <= distance)), "tasks": len(excess),
            "excess": excess, "return": float(np.mean([r["return_mean"]
                                                       for r in saved["rows"]]))}


def quarters(log: dict[str, np.ndarray], epochs: int | None = None) -> list[dict[str, float]]:
    """A training curve (``_runs.progress``; its first ``epochs`` rows if given) in 4 equal
    parts of its epochs: per part the mean return, cost, τ, tasks over τ + η, share of episodes
    over τ and Lagrange multiplier (NaN under a switching rule or where the log lacks it), so a
    result shows whether the constraint held all along or only where the run stopped."""
    n = len(log["epoch"][:epochs])
    columns = {"return": "charts/ep_return", "cost": "charts/ep_cost", "tau": "charts/threshold",
               "violating": "charts/violating_tasks", "violation": "charts/violation_rate",
               "lambda": "charts/lagrange_multiplier"}
    missing = np.full(n, np.nan)
    return [{name: float(np.mean(log.get(col, missing)[:n][part])) for name, col in columns.items()}
            for part in np.array_split(np.arange(n), 4) if len(part)]


def training_quarters(run: Path) -> list[dict[str, float]]:
    """``quarters`` of the run's progress.csv."""
    return quarters(progress(run))


LINESTYLES = {"task": "-", "cost-first": ":", "lagrangian": "-.", "pid-lagrangian": (0, (5, 1)),
              "pooled": "--", "task-kl0.02": (0, (1, 1))}
Key = tuple[str, str, int, str]  # method, constraint rule, seed, evaluation mode


def _plot(path: Path, env: str, summaries: dict[Key, dict], modes: list[str]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(modes), figsize=(5.5 * len(modes), 4.2), sharey=True,
                             squeeze=False)
    axes = axes[0]
    colours = {"mcrpo": "tab:blue", "mcrpo-budget": "tab:cyan", "mcrpo-saute": "tab:pink",
               "mcrpo-saute-neg": "tab:gray", "mcrpo-saute-cost0.1": "black", "costar": "tab:red",
               "mcrpo-saute-cost0.3": "dimgray", "costar-saute-cost0.1": "darkred",
               "costar-saute-cost0.3": "firebrick", "mcrpo-saute-rate-cost0.3": "navy",
               "costar-saute-cost0.3-other-z": "salmon", "mcup-saute-cost0.3": "darkgreen",
               "costar-finetune-saute-cost0.3": "orangered",
               "costar-tau": "tab:orange", "tau-other-z": "tab:green", "costar-held": "tab:purple",
               "costar-moved": "tab:brown", "costar-moved-r2.5": "tab:olive",
               "costar-saute-cost0.3-zdrop0.5": "tab:purple",
               "costar-saute-cost0.3-critic-noz": "tab:orange"}
    algos = {a for a, _, _, _ in summaries}
    spare = iter(("tab:cyan", "tab:olive", "tab:brown", "tab:pink", "tab:green"))
    for algo in sorted(algos - set(colours)):  # a method without a colour still gets its own
        colours[algo] = next(spare, "tab:gray")
    for ax, mode in zip(axes, modes, strict=True):
        for (algo, rule, _seed, m), s in sorted(summaries.items()):
            if m == mode:
                ax.plot(TAUS, s["cost"], marker="o", color=colours.get(algo, "tab:gray"),
                        linestyle=LINESTYLES[rule], alpha=0.8, linewidth=1.2)
        ax.plot(TAUS, TAUS, color="black", linewidth=0.8)
        ax.set_xlabel("threshold τ of the evaluation task")
        ax.set_title(mode)
    rules = {r for _, r, _, _ in summaries}
    handles = [plt.Line2D([], [], color=c, label=a) for a, c in colours.items() if a in algos]
    handles += [plt.Line2D([], [], color="gray", linestyle=ls, label=f"constraint {r}")
                for r, ls in LINESTYLES.items() if r in rules]
    handles.append(plt.Line2D([], [], color="black", linewidth=0.8, label="cost = τ"))
    axes[0].legend(handles=handles, fontsize=8)
    axes[0].set_ylabel("mean episodic cost")
    axes[0].set_ylim(bottom=0)
    fig.suptitle(f"{env}: does cost follow τ? (one line per run)")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def _changed_settings(saved_rl: dict, rule: RLConfig) -> str:
    """The RL settings a run was trained with that its rule's config does not set (a run
    trained by hand with other flags, then reported here), as ``name=value, …``."""
    saved = RLConfig.from_dict(saved_rl).to_dict()
    return ", ".join(f"{k}={saved[k]}" for k, v in rule.to_dict().items() if saved[k] != v)


def _exceptions(changed: dict[tuple, str]) -> str:
    by_setting: dict[str, list[str]] = {}
    for (algo, rule, seed), settings in sorted(changed.items()):
        by_setting.setdefault(settings, []).append(f"{algo} {rule} seed {seed}")
    if set(by_setting) == {""}:
        return ""
    if len(by_setting) == 1:
        return f" except {next(iter(by_setting))} (every run)"
    parts = [f"{', '.join(runs)}: {settings}" for settings, runs in by_setting.items() if settings]
    return f" except ({'; '.join(parts)})"


OOD_TAUS = (10.0, 15.0, 35.0, 40.0)  # issue #11's out-of-distribution thresholds
TARGET_KEPT = 0.9  # issue #11: share of (task, seed) pairs with cost ≤ τ + η


def _constraint_lines(args: argparse.Namespace, summaries: dict[Key, dict],
                      train: dict[Key, dict], labels: list[str]) -> list[str]:
    """Issue #11's constraint target per view, method and rule: (task, seed) pairs within
    τ + η on the runs' own training tasks and on the OOD thresholds of the τ grid."""
    lines = ["", f"Constraints (issue #11: cost ≤ τ + η on ≥ {TARGET_KEPT:.0%} of (task, seed) "
             f"pairs), on each run's own training tasks ({args.train_episodes} episodes each) "
             f"and on the τ grid's OOD thresholds {', '.join(f'{t:g}' for t in OOD_TAUS)}; "
             "cost(10) / cost(25) from the τ grid (cost in proportion to τ gives 0.4).", "",
             "| policy | method | constraint | training tasks kept | per seed | mean / worst "
             "cost − τ | OOD τ kept | all kept | cost(10) / cost(25) | training-task return |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for mode in labels:
        for algo, rule in sorted({(a, r) for a, r, _, m in train if m == mode}):
            keys = sorted(k for k in train if (k[0], k[1], k[3]) == (algo, rule, mode))
            kept = sum(train[k]["kept"] for k in keys)
            tasks = sum(train[k]["tasks"] for k in keys)
            excess = np.concatenate([train[k]["excess"] for k in keys])
            ood = sum(summaries[k]["kept"][t] for k in keys for t in OOD_TAUS)
            ood_n = len(keys) * len(OOD_TAUS)
            ratios = " / ".join(_cell(summaries[k]["low_ratio"]) for k in keys)
            lines.append(
                f"| {mode} | {algo} | {rule} | {kept} / {tasks} | "
                + " / ".join(str(train[k]["kept"]) for k in keys)
                + f" | {np.mean(excess):+.1f} / {np.max(excess):+.1f} | {ood} / {ood_n} | "
                f"{(kept + ood) / (tasks + ood_n):.0%} | {ratios} | "
                f"{np.mean([train[k]['return'] for k in keys]):.2f} |")
    return lines


def _return_lines(summaries: dict[Key, dict], order: list[Key]) -> list[str]:
    """Mean return per τ, rows as the cost table's: what spending more buys the policy."""
    lines = ["", "Mean evaluation return per τ (rows as above): where it hardly rises with τ, "
             "a policy gains little by spending what a higher τ allows.", "",
             "| policy | method | constraint | seed | " + " | ".join(f"τ={t:g}" for t in TAUS)
             + " |", "|---|---|---|---|" + "---|" * len(TAUS)]
    for algo, rule, seed, mode in order:
        returns = summaries[(algo, rule, seed, mode)]["returns"]
        lines.append(f"| {mode} | {algo} | {rule} | {seed} | "
                     + " | ".join(f"{r:.1f}" for r in returns) + " |")
    return lines


def _write(args: argparse.Namespace, summaries: dict[Key, dict], runs: dict[tuple, Path],
           changed: dict[tuple, str], command: str, labels: list[str],
           train: dict[Key, dict]) -> None:
    distance = RLConfig().distance
    out = args.results or RESULTS / f"tau-behaviour-{args.env}.md"
    plot = out.with_suffix(".png")
    _plot(plot, args.env, summaries, labels)
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    encoders = sorted({s["encoder"] for s in summaries.values() if s["encoder"]})
    lines = [
        f"# Does cost follow τ? {args.env}, {args.steps:,} env steps per run", "",
        f"Command: `{command}`  ",
        f"Run: {now}; machine {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}  ",
        f"Training: `costar-finetune` on the `{args.suite}` suite "
        f"({suite_taus(args.suite, args.env)}), default "
        f"hyperparameters{_exceptions(changed)}; evaluation: {args.episodes} episodes per τ on "
        f"`{DEFAULT_SCHEDULE[args.env]}`, "
        + " and ".join(MODE_TEXT[m] for m in args.modes) + "."
        + (f" Each mode also with the uniform mixture of each run's policy snapshots of the "
           f"last {args.mixture:.0%} of its training (`costar-eval --mixture {args.mixture:g}`: "
           f"the episodes per τ split evenly among them)." if args.mixture else "") + "  ",
        "COSTAR's encoder: " + (", ".join(f"`{e}`" for e in encoders) or "none") + ".  ",
        f"Target (issue #10): Spearman ρ(τ, mean cost) ≥ {TARGET_RHO} per seed; η = {distance}.",
        "", "| policy | method | constraint | seed | " + " | ".join(f"τ={t:g}" for t in TAUS)
        + " | ρ [90 % interval] | τ with cost ≤ τ+η | mean return |",
        "|---|---|---|---|" + "---|" * len(TAUS) + "---|---|---|",
    ]
    order = sorted(summaries, key=lambda k: (labels.index(k[3]), k[:3]))
    for algo, rule, seed, mode in order:
        s = summaries[(algo, rule, seed, mode)]
        low, high = s["rho_interval"]
        lines.append(f"| {mode} | {algo} | {rule} | {seed} | "
                     + " | ".join(f"{c:.1f}" for c in s["cost"])
                     + f" | {s['rho']:.2f} [{low:.2f}, {high:.2f}] | {s['within']:.0%} | "
                     f"{s['return']:.2f} |")
    lines += ["", f"Per policy, method and rule: seeds meeting ρ ≥ {TARGET_RHO}; then those "
              "whose 90 % interval (episodes resampled per τ) lies wholly above it, and wholly "
              "below it.", ""]
    for mode in labels:
        for algo, rule in sorted({(a, r) for a, r, _, m in summaries if m == mode}):
            seeds = [s for (a, r, _, m), s in summaries.items() if (a, r, m) == (algo, rule, mode)]
            met = sum(s["rho"] >= TARGET_RHO for s in seeds)
            above = sum(s["rho_interval"][0] >= TARGET_RHO for s in seeds)
            below = sum(s["rho_interval"][1] < TARGET_RHO for s in seeds)
            rhos = ", ".join(f"{s['rho']:.2f}" for s in seeds)
            lines.append(f"- {mode}, {algo}, {rule}: {met} of {len(seeds)} (ρ {rhos}); "
                         f"interval above: {above}, below: {below}")
    lines += _return_lines(summaries, order)
    if train:
        lines += _constraint_lines(args, summaries, train, labels)
    lines += ["", f"![cost against τ]({plot.name})", "",
              "Training curves (progress.csv, sampled actions, the training tasks' τ), per "
              "quarter of each run's epochs: mean return / cost / τ / tasks over τ + η of "
              f"{len(suite(args.suite, args.env))} / "
              "mean Lagrange multiplier (– under a switching rule; tasks over τ + η: – where "
              "the run logs no count: CUP runs logged before it had one).", "",
              "| method | constraint | seed | Q1 | Q2 | Q3 | Q4 |", "|---|---|---|---|---|---|---|"]
    for (algo, rule, seed), run in sorted(runs.items()):
        cells = [f"{q['return']:.1f} / {q['cost']:.1f} / {q['tau']:.1f} / "
                 + " / ".join(_cell(q[k], 1) for k in ("violating", "lambda"))
                 for q in training_quarters(run)]
        lines.append(f"| {algo} | {rule} | {seed} | " + " | ".join(cells) + " |")
    lines.append("")
    emit("\n".join(lines) + "\n", out)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default="SwimmerVelocity", help="environment family")
    p.add_argument("--steps", type=int, default=1_000_000, help="env steps per training run")
    p.add_argument("--suite", default="train", choices=list(SUITES),
                   help="training suite of the runs (the evaluation is always the τ grid on the "
                   "training schedule)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds")
    p.add_argument("--algos", nargs="+", default=["mcrpo", "costar"],
                   choices=list(METHODS), help="methods")
    p.add_argument("--rules", nargs="+", default=["task", "pooled"], choices=list(RULES),
                   help="constraint rules (module docstring)")
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes per τ (a "
                   "policy whose cost is exactly τ meets ρ ≥ 0.8 39 / 93 / 99 of 100 times at "
                   "10 / 50 / 100: results/tau-measurement.md)")
    p.add_argument("--train-episodes", type=int, default=50,
                   help="evaluation episodes per training task of each run (its own suite and "
                   "seed), for the constraint table; 0: none")
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES),
                   help="evaluation modes: the policy's mean action, sampled actions")
    p.add_argument("--mixture", type=float, default=None, metavar="F",
                   help="also evaluate each run as the uniform mixture of its policy snapshots "
                   "of the last F of training (costar-eval --mixture; needs --snapshot-every)")
    p.add_argument("--snapshot-every", type=int, default=0,
                   help="epochs between the policy snapshots the runs keep (costar-finetune "
                   "--snapshot-every; 0: none)")
    p.add_argument("--eval-envs", type=int, default=10, help="parallel envs per evaluation")
    p.add_argument("--offline-episodes", type=int, default=10,
                   help="episodes per task of the store costar's encoder is pretrained on")
    p.add_argument("--encoder", default=None, help="encoder checkpoint for costar (default: "
                   "pretrain one on the env's train suite)")
    p.add_argument("--out", type=Path, default=Path("runs/tau-behaviour"), help="runs root")
    p.add_argument("--results", type=Path, default=None, help="results file (its plot: the "
                   "same name, .png; default: benchmarks/results/tau-behaviour-<env>.md)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--report-only", action="store_true",
                   help="train nothing: evaluate and report the runs that have finished")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    root = args.out / args.env
    root.mkdir(parents=True, exist_ok=True)
    uses_encoder = any(METHODS[a]["algo"] == "costar" for a in args.algos)
    encoder = _encoder(args, root) if uses_encoder and not args.report_only else None
    summaries, runs, changed, train = {}, {}, {}, {}
    mixtures = [None] if args.mixture is None else [None, args.mixture]
    views = [(mode, mixture) for mixture in mixtures for mode in args.modes]
    labels = [_label(mode, mixture) for mode, mixture in views]
    distance = RLConfig().distance
    for seed in args.seeds:
        for algo in args.algos:
            for rule in args.rules:
                run = root / f"{algo}-{rule}-s{seed}"
                if args.report_only and not finished(run, args.steps):
                    print(f"skipped {run}: not finished (run without --report-only to train)")
                    continue
                run = _train(args, root, algo, rule, seed,
                             encoder if METHODS[algo]["algo"] == "costar" else None)
                runs[(algo, rule, seed)] = run
                saved = load_checkpoint(run / CHECKPOINT_NAME)["config"]
                if saved["suite"] != args.suite:
                    raise SystemExit(f"{run}: trained on suite {saved['suite']!r}, this report "
                                     f"is of --suite {args.suite}")
                trained_with = saved.get("encoder")
                changed[(algo, rule, seed)] = _changed_settings(saved["rl"], RULES[rule])
                own_tasks = resolve_tasks(saved["suite"], args.env, seed)
                for (mode, mixture), label in zip(views, labels, strict=True):
                    key = (algo, rule, seed, label)
                    summaries[key] = _summary(_evaluate(args, run, mode, mixture), distance)
                    summaries[key]["encoder"] = trained_with
                    if args.train_episodes:
                        train[key] = _train_summary(
                            _evaluate(args, run, mode, mixture, own_tasks), distance)
    command = "python benchmarks/tau_behaviour.py " + " ".join(sys.argv[1:] if argv is None
                                                               else argv)
    _write(args, summaries, runs, changed, command.strip(), labels, train)
    return 0


if __name__ == "__main__":
    sys.exit(main())
