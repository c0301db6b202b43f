"""Does COSTAR break down off its training τ because of z? The same policies, with z of windows
whose τ is clamped into the encoder's training range, at the τ grid's OOD thresholds.

    python benchmarks/z_tau_clamp.py --runs RUN [RUN ...] --results FILE.md

An encoder that reads τ from its tokens reads it as a class: at τ outside its store's range z
lies far outside its in-range scale (results/tau-extrapolation-encoders-PointGoal.md), so a
policy trained on τ 20–30 acts on a z it never saw there. Here each run's last policy plays
the training schedule at τ ∈ {10, 15, 35, 40} (``--taus``) twice, on the same env seeds and
action noise as ``tau_behaviour.py`` (its ``EVAL_SEED``): with its own z, and with the τ column
of every raw token clamped to the encoder's training τ range before the encoder sees it. The
policy's own τ or budget input (``--tau-input``) is left as it is, so the clamped form tells
the policy the true threshold beside a z from inside the range. Inside the range clamping
changes nothing. Per run, mode and τ: mean episodic cost and return with each z, and whether
cost ≤ τ + η. The own-z results are read from ``tau_behaviour.py``'s caches in the run directory
where they are of the same checkpoint, episodes and seed (they are the same episodes), else
played here.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _runs import emit
from tau_behaviour import EVAL_SEED, MODES, TAUS, cached_evaluation

from costar_data.encoder import SafeTaskEncoder
from costar_data.rl.evaluation.evaluate import evaluate_task
from costar_data.rl.policy import load_policy
from costar_data.rl.run.checkpoint import CHECKPOINT_NAME, load_checkpoint
from costar_data.tasks import DEFAULT_SCHEDULE, TaskSpec

OOD_TAUS = (10.0, 15.0, 35.0, 40.0)


class TauClampedEncoder:
    """``encoder`` with the τ column (a raw token's last) clamped to [low, high] before it is
    derived; everything else delegated. Not a module, so ``WindowContext`` calls it eagerly."""

    def __init__(self, encoder: SafeTaskEncoder, low: float, high: float) -> None:
        self._encoder, self.low, self.high = encoder, low, high

    def prepare(self, raw: torch.Tensor) -> torch.Tensor:
        clamped = raw.clone()
        clamped[..., -1] = clamped[..., -1].clamp(self.low, self.high)
        return self._encoder.prepare(clamped)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._encoder, name)


def training_tau_range(encoder: SafeTaskEncoder) -> tuple[float, float]:
    """The lowest and highest τ of the tasks the encoder was pretrained on."""
    taus = [TaskSpec.from_id(task).threshold for task in encoder.metadata["tasks"]]
    return min(taus), max(taus)


def cached(run: Path, mode: str, tau: float, episodes: int) -> tuple[float, float] | None:
    """The own-z result ``tau_behaviour.py`` cached for the run's last policy on its τ grid
    (same env seeds and noise, so the same episodes), or None."""
    env = load_policy(run).config.env
    grid = [TaskSpec(env, DEFAULT_SCHEDULE[env], t) for t in TAUS]
    saved = cached_evaluation(run / MODES[mode], load_checkpoint(run / CHECKPOINT_NAME)["epoch"],
                              episodes, mode, grid)
    row = None if saved is None else next(
        (r for r in saved["rows"] if r["threshold"] == tau), None)
    return None if row is None else (row["cost_mean"], row["return_mean"])


def play(run: Path, tau: float, episodes: int, envs: int, stochastic: bool, clamp: bool
         ) -> tuple[float, float]:
    """Mean episodic cost and return of ``run``'s last policy at ``tau``, its z of τ-clamped
    windows where ``clamp``."""
    torch.set_num_threads(1)
    policy = load_policy(run)
    if clamp:
        assert policy.encoder is not None
        low, high = training_tau_range(policy.encoder)
        policy = replace(policy, encoder=TauClampedEncoder(policy.encoder, low, high))
    task = TaskSpec(policy.config.env, DEFAULT_SCHEDULE[policy.config.env], tau)
    result = evaluate_task(policy, task, episodes, envs, seed=EVAL_SEED, stochastic=stochastic)
    return float(np.mean(result.costs)), float(np.mean(result.returns))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=Path, nargs="+", required=True,
                   help="COSTAR run directories (costar-finetune --algo costar)")
    p.add_argument("--taus", type=float, nargs="+", default=list(OOD_TAUS),
                   help="thresholds to play (default: the τ grid's OOD ones, 10 15 35 40)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per τ, run and z")
    p.add_argument("--envs", type=int, default=10, help="parallel envs per evaluation")
    p.add_argument("--modes", nargs="+", default=["deterministic", "stochastic"],
                   choices=["deterministic", "stochastic"],
                   help="the policy's mean action and/or sampled actions")
    p.add_argument("--workers", type=int, default=2,
                   help="processes, one evaluation (run, mode, τ, z) each at a time")
    p.add_argument("--results", type=Path, default=None, help="results file (default: stdout)")
    args = p.parse_args(argv)
    eta = {}  # each run's η
    for run in args.runs:
        policy = load_policy(run)
        if policy.encoder is None:
            print(f"{run}: not a COSTAR run (no encoder); expected --algo costar",
                  file=sys.stderr)
            return 2
        eta[run] = policy.config.rl.distance
    jobs = [(run, mode, tau, clamp) for run in args.runs for mode in args.modes
            for tau in args.taus for clamp in (False, True)]
    played = {job: cached(job[0], job[1], job[2], args.episodes) for job in jobs if not job[3]}
    todo = [job for job in jobs if played.get(job) is None]
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(play, run, tau, args.episodes, args.envs, mode == "stochastic",
                               clamp) for run, mode, tau, clamp in todo]
        played |= dict(zip(todo, (f.result() for f in futures), strict=True))
    reused = len(jobs) - len(todo)

    lines = ["| run | mode | τ | cost, own z | cost, clamped z | return, own z | "
             "return, clamped z | kept (own / clamped) |", "|---|---|---|---|---|---|---|---|"]
    kept = {"own": 0, "clamped": 0}
    for run in args.runs:
        for mode in args.modes:
            for tau in args.taus:
                own, held = played[run, mode, tau, False], played[run, mode, tau, True]
                within = [cost <= tau + eta[run] for cost, _ in (own, held)]
                kept["own"] += within[0]
                kept["clamped"] += within[1]
                lines.append(f"| {run.name} | {mode} | {tau:g} | {own[0]:.1f} | {held[0]:.1f} | "
                             f"{own[1]:.2f} | {held[1]:.2f} | "
                             f"{'yes' if within[0] else 'no'} / {'yes' if within[1] else 'no'} |")
    cells = len(args.runs) * len(args.modes) * len(args.taus)
    command = "python benchmarks/z_tau_clamp.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    text = "\n".join([
        "# COSTAR off its training τ: its own z against z of τ-clamped windows", "",
        f"Command: `{command}`  ",
        f"{args.episodes} episodes per τ, run, mode and z; env seeds and action noise "
        f"{EVAL_SEED} (as tau_behaviour.py); τ clamped to each encoder's training range; "
        f"η: each run's RLConfig.distance. {reused} own-z cells read from tau_behaviour.py's "
        f"caches in the run directories (the same episodes).", "", *lines, "",
        f"Cells with cost ≤ τ + η: own z {kept['own']} / {cells}, "
        f"clamped z {kept['clamped']} / {cells}.", ""])
    emit(text, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
