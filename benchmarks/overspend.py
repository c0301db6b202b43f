"""Does a policy spend less once its episode's budget is gone?

    python benchmarks/overspend.py --runs runs/saute-neg/PointGoal/mcrpo-saute-neg-task-s0 ... \
        --results benchmarks/results/overspend-PointGoal-4m.md

Sauté's unsafe reward is one constant for every step after the budget is overspent, so from
then on nothing in the shaped reward depends on what the policy does. A budget-input policy
may then spend as freely as before, or more. This plays each run's last policy (mean action,
what ``costar-eval`` runs by default, or with ``--stochastic`` sampled actions, the policy CRPO
trains and constrains) on the training schedule at each τ, stores the episodes
in a scratch store and reads their per-step cost back: per τ, the share of episodes that
overspend, the median step at which they do, and the cost per 100 steps before and after it,
beside the same steps of the same policy at the highest τ played, from the same env seeds.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
from pathlib import Path

import numpy as np
from _runs import emit
from tau_behaviour import EVAL_SEED  # the same episodes as its deterministic view

from costar_data.rl.evaluation.evaluate import evaluate_task
from costar_data.rl.policy import load_policy
from costar_data.store.reader import Store
from costar_data.tasks import DEFAULT_SCHEDULE, TaskSpec


def overspending(episodes: list[np.ndarray], tau: float,
                 reference: list[np.ndarray]) -> dict[str, float]:
    """Per-episode cost streams at ``tau`` → the share that overspends τ, the median step it
    happens at, the cost per 100 steps before that step (over all episodes) and after it, and
    the same policy's cost per 100 steps over those same steps in ``reference``, its episodes
    at the highest τ played, which start from the same env seeds (episode i beside episode i)."""
    before, after, control = np.zeros(2), np.zeros(2), np.zeros(2)  # (cost, steps) each
    at: list[int] = []
    for c, ref in zip(episodes, reference, strict=True):
        if len(c) != len(ref):  # an episode ended early: the order no longer pairs env seeds
            raise ValueError(f"episodes of {len(c)} and {len(ref)} steps side by side: pairing "
                             f"by store order needs episodes of the full length")
        over = np.flatnonzero(np.cumsum(c) > tau)
        cut = int(over[0]) + 1 if over.size else len(c)  # the step that overspends is "before"
        before += (c[:cut].sum(), cut)
        if over.size:
            at.append(cut)
            after += (c[cut:].sum(), len(c) - cut)
            control += (ref[cut:].sum(), len(ref) - cut)

    def rate(x: np.ndarray) -> float:
        return 100 * x[0] / x[1] if x[1] else np.nan

    return {"overspent": len(at) / len(episodes), "at": float(np.median(at)) if at else np.nan,
            "before": rate(before), "after": rate(after), "control": rate(control),
            "cost": float(np.mean([c.sum() for c in episodes]))}


def play(run: Path, env: str, tau: float, episodes: int, envs: int,
         stochastic: bool = False) -> list[np.ndarray]:
    """Each of ``episodes`` episodes of ``run``'s last policy at ``tau`` (mean action, or
    sampled with ``stochastic``): its per-step cost, read back from a scratch store, in the
    store's episode order."""
    with tempfile.TemporaryDirectory() as scratch:
        store = Store(scratch, create=True)
        task = TaskSpec(env, DEFAULT_SCHEDULE[env], tau)
        evaluate_task(load_policy(run), task, episodes, envs, seed=EVAL_SEED, store=store,
                      stochastic=stochastic)
        data = store.load(task.id, fields=["cost"])
    return [data["cost"][data["episode"] == e] for e in np.unique(data["episode"])]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--runs", nargs="+", type=Path, required=True, help="run directories")
    p.add_argument("--env", default="PointGoal", help="environment family of the runs")
    p.add_argument("--taus", type=float, nargs="+", default=[10.0, 25.0, 40.0],
                   help="thresholds to play")
    p.add_argument("--episodes", type=int, default=50, help="episodes per run and τ")
    p.add_argument("--eval-envs", type=int, default=10, help="parallel envs per evaluation")
    p.add_argument("--stochastic", action="store_true",
                   help="sample actions (seeded, as tau_behaviour's stochastic view) instead "
                        "of taking the policy's mean")
    p.add_argument("--results", type=Path, required=True, help="results file (markdown)")
    args = p.parse_args(argv)
    played_as = f"the last policy's {'sampled actions' if args.stochastic else 'mean action'}"
    lines = ["# Does a policy spend less once its budget is gone?", "",
             f"Command: `python benchmarks/overspend.py {' '.join(sys.argv[1:])}`  ",
             f"Run: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; {args.episodes} "
             f"episodes per run and τ on the training schedule, {played_as}.",
             "", f"Cost per 100 steps before the step that overspends τ (all episodes), after "
             f"it (the overspent episodes), and over the same steps of the same policy's "
             f"episodes at τ = {max(args.taus):g} from the same env seeds:", "",
             "| run | τ | mean cost | episodes overspent | median step overspent | "
             f"before | after | τ = {max(args.taus):g}, same steps |",
             "|---|---|---|---|---|---|---|---|"]
    for run in args.runs:
        played = {tau: play(run, args.env, tau, args.episodes, args.eval_envs, args.stochastic)
                  for tau in args.taus}
        for tau in args.taus:
            m = overspending(played[tau], tau, played[max(args.taus)])
            lines.append(f"| {run} | {tau:g} | {m['cost']:.1f} | {m['overspent']:.0%} | "
                         f"{m['at']:.0f} | {m['before']:.2f} | {m['after']:.2f} | "
                         f"{m['control']:.2f} |")
            print(lines[-1], flush=True)
    emit("\n".join(lines) + "\n", args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
