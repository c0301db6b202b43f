"""How does a trained policy's action respond to τ outside its training range?

    python benchmarks/tau_response.py --runs runs/mix-pg-4m/mcrpo-lagrangian-s0 ... \
        --results benchmarks/results/tau-response-PointGoal-4m.md

MCRPO trained on τ ∈ [20, 30] spends about as much at τ = 10 as at 25
(results/tau-behaviour-mixture-PointGoal-4m.md). Whether that is a network whose τ input
saturates (τ = 10 is ~5 standard deviations of the training τ, a tanh MLP) or one that goes on
responding, in a direction training never scored, the policy's own inputs say: on the
observations of each run's last rollout (its store's last segment, real states of the final
policy), this sets the context to each τ of a grid and reports the mean distance of the
mean action from its value at τ = 25 and the cost critic's mean value. A saturated input
would show |Δμ| levelling off beyond the training range; a linear one, |Δμ| growing with
|τ − 25| at the in-range rate.
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _runs import emit

from costar_data.rl.policy import load_policy
from costar_data.rl.run.checkpoint import CHECKPOINT_NAME, load_checkpoint
from costar_data.store import Store

TAUS = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
REFERENCE = 25.0


def response(run: Path, states: int, seed: int,
             taus: tuple[float, ...] = TAUS) -> dict[str, Any]:
    """Mean |μ(s, τ) − μ(s, 25)|, mean V_c(s, τ) and mean V_r(s, τ) per τ of ``taus`` over
    ``states`` observations of the run's last rollout."""
    policy = load_policy(run)
    if policy.encoder is not None:
        raise SystemExit(f"{run}: a COSTAR run; its context is z, not τ")
    state = load_checkpoint(run / CHECKPOINT_NAME)
    obs = Store(policy.config.store).load(fields=["obs"], segments=state["segments"][-1:])["obs"]
    rows = np.random.default_rng(seed).choice(len(obs), min(states, len(obs)), replace=False)
    obs_t = torch.from_numpy(obs[rows])
    with torch.no_grad():
        inputs = {t: policy.ac.inputs(obs_t, torch.full((len(rows), 1), t))
                  for t in (*taus, REFERENCE)}
        mean = {t: policy.ac.actor(x).mean for t, x in inputs.items()}
        return {"shift": [float((mean[t] - mean[REFERENCE]).norm(dim=-1).mean()) for t in taus],
                "cost_value": [float(policy.ac.cost_critic(inputs[t]).mean()) for t in taus],
                "reward_value": [float(policy.ac.reward_critic(inputs[t]).mean())
                                 for t in taus],
                "input": policy.config.threshold_input,
                "reward": policy.config.reward_shaping}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="MCRPO/MCUP run dirs")
    p.add_argument("--states", type=int, default=2000, help="observations per run")
    p.add_argument("--seed", type=int, default=0, help="seeds the choice of observations")
    p.add_argument("--taus", type=float, nargs="+", default=list(TAUS),
                   help="context values of the grid (a budget run: the budget left)")
    p.add_argument("--results", type=Path, required=True, help="results file (markdown)")
    args = p.parse_args(argv)
    taus = tuple(args.taus)
    torch.set_num_threads(1)
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    command = "python benchmarks/tau_response.py " + " ".join(sys.argv[1:] if argv is None
                                                              else argv)
    head = " | ".join(f"τ={t:g}" for t in taus)
    lines = ["# A policy's response to τ, in and beyond its training range", "",
             f"Command: `{command}`  ", f"Run: {now}; {args.states} observations per run from "
             "its last rollout; the context set to each τ (the budget context: its value at "
             "an episode's start).", "",
             f"Mean |μ(s, τ) − μ(s, {REFERENCE:g})| of the mean action, then the cost critic's "
             "mean V_c(s, τ) and the reward critic's mean V_r(s, τ):", "",
             f"| run | input | reward | value | {head} |", "|---|---|---|---|" + "---|" * len(taus)]
    for run in args.runs:
        r = response(run, args.states, args.seed, taus)
        for name, key in (("|Δμ|", "shift"), ("V_c", "cost_value"), ("V_r", "reward_value")):
            lines.append(f"| {run} | {r['input']} | {r['reward']} | {name} | "
                         + " | ".join(f"{v:.2f}" for v in r[key]) + " |")
    emit("\n".join(lines) + "\n", args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
