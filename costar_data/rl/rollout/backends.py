"""Where the online loop's rollouts run: in the learner's process (``local``, the default) or on
Ray actors (``ray``, see ``rl.rollout.ray_backend``). The loop drives both the same way, per epoch::

    epoch = rollouts.collect(generation, encoder_hash, on_open=record_pending, progress=bar)
    ... update the policy from epoch.rollout ...
    rollouts.encoder_changed()            # finetune mode, after the encoder's update

``collect`` opens every worker's segment, hands their paths to ``on_open`` before any episode
is written, rolls out one epoch with the learner's current weights, and returns every worker's
share joined (:class:`EpochRollouts`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Protocol

from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.context import Context
from costar_data.rl.rollout.worker import EpochRollouts, RolloutWorker, WorkerEpoch, WorkerSpec

BACKENDS = ("local", "ray")
SegmentPaths = tuple[str, str]  # (final, .partial) path of a segment being written


class StepObserver(Protocol):
    def advance(self, steps: int) -> None: ...


class Rollouts(Protocol):
    def collect(self, generation: int, encoder_hash: str | None,
                on_open: Callable[[list[SegmentPaths]], None],
                progress: StepObserver) -> EpochRollouts: ...

    def encoder_changed(self) -> None: ...

    def close(self) -> None: ...


def drain(items: Iterable[int | WorkerEpoch], progress: StepObserver) -> WorkerEpoch:
    """Run one worker's ``collect`` to its end, showing its progress; returns its epoch."""
    result = None
    for item in items:
        if isinstance(item, WorkerEpoch):
            result = item
        else:
            progress.advance(item)
    if result is None:
        raise RuntimeError("rollout worker ended its epoch without a result")
    return result


class LocalRollouts:
    """Every env in the learner's process, acting with the learner's own policy and encoder."""

    def __init__(self, spec: WorkerSpec, ac: ActorCritic,
                 context: Context) -> None:
        self.context = context
        self.worker = RolloutWorker(spec, ac, context)

    def collect(self, generation: int, encoder_hash: str | None,
                on_open: Callable[[list[SegmentPaths]], None],
                progress: StepObserver) -> EpochRollouts:
        on_open([self.worker.open_segment(generation, encoder_hash)])
        return EpochRollouts.gather([drain(self.worker.collect(generation), progress)])

    def encoder_changed(self) -> None:
        self.context.refresh()  # the worker's context holds the learner's encoder itself

    def close(self) -> None:
        self.worker.close()


def worker_specs(spec: WorkerSpec, shares: Sequence[tuple[int, int]]) -> list[WorkerSpec]:
    """``spec`` (covering every env) cut into one spec per (first env, count) share."""
    return [replace(spec, first_env=first, num_envs=count) for first, count in shares]
