"""What COSTAR's context costs a rollout step, and how its encoder call overlaps the env step.

    python benchmarks/rollout.py            # writes benchmarks/results/rollout.md (~2 min)
    python benchmarks/rollout.py --quick    # 2 short rounds, same table (smoke check)

The loop benchmark (``loop.py``) times whole ``train()`` calls, a fresh process each: on this
shared machine its repeats of one variant differ by up to 1.5x, more than the context's share.
This one times the rollout alone, in one process, with warm TorchScript traces: the loop's own
``EnvStepper`` (16 sync envs of the train suite, the policy sampling actions and updating its
normaliser, episodes recorded, nothing stored) under each context, variants taking turns in
short rounds in an order that rotates per round, so load from other processes hits them alike:

- ``tau``: MCRPO's context, τ alone (what COSTAR is compared with);
- ``lag0``: z of each env's latest window, the window update and encoder call on the step's
  critical path (``--z-lag 0``);
- ``lag1``: the default, z one transition older, each step's window update (one trace) started
  with TorchScript's fork on torch's inter-op pool while the envs step;
- ``lag1-thread``: the same trace run by a Python worker thread (``ThreadPoolExecutor``), the
  way ``--z-lag 1`` ran it until 2026-12-25: that thread takes the GIL to start each call and
  to return.

The encoder is the default ``EncoderConfig`` (k = 64), randomly initialised (its cost does not
depend on its weights). Reported per env and variant: µs per vector step (16 env steps), median
(min-max) over rounds; the loop's step buckets (policy = acting, env = ``VectorEnv.step``,
encoder = window update + the wait for the call, buffers = episode recording); and each round's
ratio to ``tau`` and of ``lag1`` to ``lag1-thread``, medians (min-max) of the rounds. Then
what starting one update costs the stepping thread, per launcher (``LAUNCHES`` starts of the
warm trace on the windows as the rounds left them, each waited for outside the timer).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import torch
from _runs import emit

from costar_data.encoder import EncoderConfig, SafeTaskEncoder
from costar_data.encoder.features import token_dim
from costar_data.envs import EPISODE_STEPS
from costar_data.rl.config import RLConfig
from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.context import ThresholdContext, TracedCalls, WindowContext
from costar_data.rl.rollout.runner import TIMING_BUCKETS, EnvStepper
from costar_data.rl.rollout.vec_env import make_vector_env
from costar_data.tasks import suite

RESULTS = Path(__file__).parent / "results" / "rollout.md"
ENVS = ("PointGoal", "SwimmerVelocity")
VARIANTS = ("tau", "lag0", "lag1", "lag1-thread")
NUM_ENVS = 16
LAUNCHES = 300


class _Waitable:
    """A ``concurrent.futures`` future with ``torch.Future``'s ``wait``."""

    def __init__(self, future: Future) -> None:
        self.future = future

    def wait(self) -> object:
        return self.future.result()


class ThreadCalls(TracedCalls):
    """The traced calls, each step's update run by a Python worker thread instead of fork."""

    def __init__(self, module: torch.nn.Module) -> None:
        super().__init__(module)
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="costar-z")

    def launch_advance(self, tokens: torch.Tensor, row: torch.Tensor, mask: torch.Tensor,
                       full: bool) -> torch.Future:
        def call() -> object:
            with torch.no_grad():
                return self.advance(tokens, row, mask, full)
        return _Waitable(self._worker.submit(call))  # type: ignore[return-value]


def _stepper(env: str, variant: str, seed: int) -> EnvStepper:
    envs = make_vector_env(suite("train", env, seed), NUM_ENVS, seed)
    obs_dim = envs.single_observation_space.shape[0]
    act_dim = envs.single_action_space.shape[0]
    if variant == "tau":
        context: ThresholdContext | WindowContext = ThresholdContext(NUM_ENVS)
    else:
        encoder = SafeTaskEncoder(EncoderConfig(), obs_dim, act_dim, env=env)
        context = WindowContext(NUM_ENVS, encoder, lag=0 if variant == "lag0" else 1)
        if variant == "lag1-thread":
            context._calls = ThreadCalls(encoder)
    ac = ActorCritic(obs_dim, context.dim, act_dim, RLConfig())
    stepper = EnvStepper(envs, ac, context, EPISODE_STEPS, variant, update_norm=True)
    stepper.reset(seed)
    return stepper


def _round(stepper: EnvStepper, steps: int) -> dict[str, float]:
    """Step ``steps`` times; µs per step in all and in each bucket."""
    stepper.timings = dict.fromkeys(TIMING_BUCKETS, 0.0)
    started = time.perf_counter()
    for _ in range(steps):
        stepper.end_episodes(stepper.step(), generation=0)
    stepper.context.settle()
    result = {"step": time.perf_counter() - started, **stepper.timings}
    return {key: 1e6 * value / steps for key, value in result.items()}


def _launch_us(context: WindowContext) -> list[float]:
    """µs to start each of ``LAUNCHES`` window updates (the call only, not the update) with the
    context's launcher, on its windows as they stand and one new transition of zeros."""
    context.settle()
    row = torch.zeros(NUM_ENVS, token_dim(context.obs_dim, context.act_dim))
    mask = torch.from_numpy(context.mask.copy())
    full = bool(context.mask[:, 0].all())
    calls = context._calls  # the launcher is what is timed
    times = []
    for _ in range(LAUNCHES):
        started = time.perf_counter()
        future = calls.launch_advance(context.tokens, row, mask, full)
        times.append(1e6 * (time.perf_counter() - started))
        future.wait()
    return times


def _fmt(values: list[float], digits: int = 0) -> str:
    return (f"{statistics.median(values):,.{digits}f} "
            f"({min(values):,.{digits}f}–{max(values):,.{digits}f})")


def _report(args: argparse.Namespace, runs: dict, launches: dict,
            load: tuple[float, float]) -> str:
    command = "python benchmarks/rollout.py" + (" --quick" if args.quick else "")
    lines = [
        "# What COSTAR's context costs a rollout step", "",
        f"Command: `{command}`  ",
        f"Run: {NUM_ENVS} sync envs, {args.steps} vector steps per round, {args.rounds} rounds "
        "per variant after a warm-up round, "
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; 1-min load average "
        f"{load[0]:.2f} before, {load[1]:.2f} after  ",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared "
        f"with the rest of the team), Python {platform.python_version()}, torch "
        f"{torch.__version__}, 1 intra-op thread, {torch.get_num_interop_threads()} inter-op", "",
        "µs per vector step (16 env steps), median (min–max) over rounds; buckets are medians; "
        "ratios are each round's, side by side, median (min–max).", "",
        "| env | variant | µs / vector step | policy | env | encoder | buffers | vs tau "
        "| lag1 / lag1-thread |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for env in ENVS:
        for variant in VARIANTS:
            rounds = runs[env][variant]
            vs_tau = [r["step"] / t["step"] for r, t in zip(rounds, runs[env]["tau"], strict=True)]
            thread = "–"
            if variant == "lag1":
                thread = _fmt([r["step"] / t["step"] for r, t in
                               zip(rounds, runs[env]["lag1-thread"], strict=True)], 2)
            buckets = [f"{statistics.median(r[b] for r in rounds):,.0f}"
                       for b in ("policy", "env", "encoder", "buffers")]
            lines.append(f"| {env} | {variant} | {_fmt([r['step'] for r in rounds])} | "
                         + " | ".join(buckets) + f" | {_fmt(vs_tau, 2)} | {thread} |")
    lines.append("")
    for env in ENVS:
        extra = {v: [r["step"] - t["step"] for r, t in
                     zip(runs[env][v], runs[env]["tau"], strict=True)] for v in VARIANTS[1:]}
        lines.append(f"- {env}: COSTAR's context adds {statistics.median(extra['lag1']):,.0f} µs "
                     f"per vector step to MCRPO's rollout with `--z-lag 1` "
                     f"({statistics.median(extra['lag1']) / NUM_ENVS:,.0f} µs per env step), "
                     f"{statistics.median(extra['lag1-thread']):,.0f} with the update on a "
                     f"Python thread, {statistics.median(extra['lag0']):,.0f} with `--z-lag 0`.")
    lines += ["", f"Starting one update, as the stepping thread pays it (µs, median (min–max) "
              f"of {LAUNCHES} starts of the warm trace, each waited for outside the timer):", "",
              "| env | fork (lag1) | Python thread (lag1-thread) |", "|---|---|---|"]
    for env in ENVS:
        lines.append(f"| {env} | {_fmt(launches[env]['lag1'], 1)} | "
                     f"{_fmt(launches[env]['lag1-thread'], 1)} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400, help="vector steps per round")
    parser.add_argument("--rounds", type=int, default=7, help="timed rounds per variant")
    parser.add_argument("--quick", action="store_true", help="2 rounds of 100 steps")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.quick:
        args.steps, args.rounds = 100, 2
    torch.set_num_threads(1)
    load_before = os.getloadavg()[0]
    runs: dict[str, dict[str, list[dict[str, float]]]] = {}
    launches: dict[str, dict[str, list[float]]] = {}
    for env in ENVS:
        steppers = {v: _stepper(env, v, seed=0) for v in VARIANTS}
        runs[env] = {v: [] for v in VARIANTS}
        for stepper in steppers.values():
            _round(stepper, args.steps // 2)  # traces, first calls, normaliser start
        for r in range(args.rounds):
            turn = r % len(VARIANTS)  # no variant always runs first or last
            for variant in VARIANTS[turn:] + VARIANTS[:turn]:
                runs[env][variant].append(_round(steppers[variant], args.steps))
            print(f"{env} round {r + 1}/{args.rounds}: " + ", ".join(
                f"{v} {runs[env][v][-1]['step']:,.0f}" for v in VARIANTS), flush=True)
        launches[env] = {v: _launch_us(steppers[v].context) for v in ("lag1", "lag1-thread")}
        for stepper in steppers.values():
            stepper.envs.close()
    report = _report(args, runs, launches, (load_before, os.getloadavg()[0]))
    emit(report, args.out)
    print(report)


if __name__ == "__main__":
    main()
