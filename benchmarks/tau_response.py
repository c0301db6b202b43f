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

A COSTAR run trained with ``--tau-input`` acts on [z, τ]: its states are those after a full
window of its last rollout, with the z the encoder gives that window, and the report adds the
mean |Δμ| when each state's z is swapped for another state's (τ at 25). That says which input
the actor reads: a policy whose cost is flat in τ may be steering by z (which reads the recent
cost) instead of by the budget.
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

from costar_data.encoder.probe import encode_windows, full_windows, windows_ending_at
from costar_data.rl.policy import TrainedPolicy, load_policy
from costar_data.rl.run.checkpoint import CHECKPOINT_NAME, load_checkpoint
from costar_data.store import Store

TAUS = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
REFERENCE = 25.0


def _states(policy: TrainedPolicy, segment: list[str], states: int, seed: int
            ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``states`` observations of the run's last rollout and, for COSTAR, the z the policy acted
    on there: the encoder's z of the k transitions before each (only states with a full
    window, as after the first k − 1 steps of an episode)."""
    store = Store(policy.config.store)
    rng = np.random.default_rng(seed)
    if policy.encoder is None:
        obs = store.load(fields=["obs"], segments=segment)["obs"]
        rows = rng.choice(len(obs), min(states, len(obs)), replace=False)
        return torch.from_numpy(obs[rows]), None
    k = policy.encoder.config.window
    data = store.load(segments=segment)
    raw, _, ends = full_windows(data, k)
    order = np.lexsort((data["t"], data["episode"]))
    ends = np.sort(rng.choice(ends, min(states, len(ends)), replace=False))
    z = torch.from_numpy(encode_windows(policy.encoder, windows_ending_at(raw, ends, k)))
    return torch.from_numpy(data["next_obs"][order][ends]), z


def response(run: Path, states: int, seed: int,
             taus: tuple[float, ...] = TAUS) -> dict[str, Any]:
    """Mean |μ(s, τ) − μ(s, 25)|, mean V_c(s, τ) and mean V_r(s, τ) per τ of ``taus`` over
    ``states`` observations of the run's last rollout; for COSTAR with τ beside z, also the
    mean |Δμ| when each state's z is swapped for another state's (τ at 25), so the two inputs'
    pull on the action compare."""
    policy = load_policy(run)
    if policy.encoder is not None and not policy.config.tau_input:
        raise SystemExit(f"{run}: a COSTAR run without --tau-input; its context is z alone")
    state = load_checkpoint(run / CHECKPOINT_NAME)
    obs_t, z = _states(policy, state["segments"][-1:], states, seed)

    def inputs(tau: float, z_rows: torch.Tensor | None = z) -> torch.Tensor:
        context = torch.full((len(obs_t), 1), tau)
        return policy.ac.inputs(obs_t, context if z_rows is None
                                else torch.cat([z_rows, context], dim=-1))

    with torch.no_grad():
        x = {t: inputs(t) for t in (*taus, REFERENCE)}
        mean = {t: policy.ac.actor(v).mean for t, v in x.items()}
        swapped = float("nan")
        if z is not None:
            other = z[torch.randperm(len(z), generator=torch.Generator().manual_seed(seed))]
            swapped = float((policy.ac.actor(inputs(REFERENCE, other)).mean
                             - mean[REFERENCE]).norm(dim=-1).mean())
        return {"shift": [float((mean[t] - mean[REFERENCE]).norm(dim=-1).mean()) for t in taus],
                "cost_value": [float(policy.ac.cost_critic(x[t]).mean()) for t in taus],
                "reward_value": [float(policy.ac.reward_critic(x[t]).mean()) for t in taus],
                "z_swap": swapped, "method": policy.method,
                "input": policy.config.threshold_input,
                "reward": policy.config.reward_shaping}


def cost_value_range(result: dict[str, Any], taus: tuple[float, ...]) -> float:
    """V_c at the grid's largest τ minus at its smallest: how much the cost critic expects
    spending to grow with the budget."""
    values = result["cost_value"]
    return float(values[taus.index(max(taus))] - values[taus.index(min(taus))])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, nargs="+", required=True,
                   help="run dirs: MCRPO/MCUP, or COSTAR trained with --tau-input")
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
             "mean V_c(s, τ) and the reward critic's mean V_r(s, τ); z swapped (COSTAR): mean "
             "|Δμ| at τ = 25 when each state's z is another state's:", "",
             f"| run | method | input | reward | value | {head} | z swapped |",
             "|---|---|---|---|---|" + "---|" * (len(taus) + 1)]
    summary = [
        "", "Per run: the mean action's shift from τ = 25 to 10, the cost critic's range over "
        f"the grid (V_c at τ = {max(taus):g} minus at τ = {min(taus):g}; near 0: a cost critic "
        "blind to τ, which in the studies' CRPO runs went with cost that does not follow τ, "
        "`results/tau-response-span-saute-cost0.3-study-PointGoal-6m.md`), and the z swap:",
        "", "| run | method | \\|Δμ\\| 25 → 10 | V_c range | z swapped |", "|---|---|---|---|---|"]
    for run in args.runs:
        r = response(run, args.states, args.seed, taus)
        has_z = r["z_swap"] == r["z_swap"]  # NaN without z
        swap = f"{r['z_swap']:.2f}" if has_z else "–"
        for name, key in (("\\|Δμ\\|", "shift"), ("V_c", "cost_value"), ("V_r", "reward_value")):
            lines.append(f"| {run} | {r['method']} | {r['input']} | {r['reward']} | {name} | "
                         + " | ".join(f"{v:.2f}" for v in r[key])
                         + f" | {swap if key == 'shift' and has_z else ''} |")
        to_ten = f"{r['shift'][taus.index(10.0)]:.2f}" if 10.0 in taus else "–"
        summary.append(f"| {run} | {r['method']} | {to_ten} | {cost_value_range(r, taus):.2f} "
                       f"| {swap} |")
    emit("\n".join(lines + summary) + "\n", args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
