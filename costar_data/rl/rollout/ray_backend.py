"""The online loop's rollouts on Ray: one actor per rollout worker, weights broadcast each epoch.

Each actor owns a :class:`RolloutWorker` over its slice of the envs, with its own policy copy
and, for COSTAR, its own copy of the encoder (sent once, when the actor starts). Per epoch the
learner

1. has every actor open its segment, and records them all as pending before any episode exists;
2. puts the policy's ``state_dict`` (and the encoder's, when finetuning changed it) into Ray's
   object store once; every actor loads it, so all act with the learner's current weights;
3. streams every actor's progress into the one progress bar and gathers their epochs;
4. merges the workers' input statistics into its own normaliser (they each saw only their envs).

Segments go straight from each actor to the store through the store's writer, so the store must
be on a filesystem every node mounts at the same path (docs/SCALING.md). Actors are never
restarted: a worker whose process or node dies stops the run (:class:`RolloutWorkerLostError`); the
checkpoint holds the last finished epoch and ``--resume`` runs the unfinished one again,
removing its segments first (``rl.run.checkpoint``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import torch

from costar_data.cluster import connect, first_line, import_ray, is_private
from costar_data.rl.config import RLConfig
from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.backends import SegmentPaths, StepObserver
from costar_data.rl.rollout.context import DEFAULT_CONTEXT, ContextOptions, Encoder, make_context
from costar_data.rl.rollout.worker import EpochRollouts, RolloutWorker, WorkerEpoch, WorkerSpec

# Seconds a finished run gives its actors to close their envs before they are killed.
_CLOSE_GRACE_S = 30.0


class RolloutWorkerLostError(RuntimeError):
    """A rollout worker's process, node or connection died mid-epoch."""


class _RolloutActor:
    """The Ray actor around one :class:`RolloutWorker` (its own policy and encoder copies)."""

    def __init__(self, spec: WorkerSpec, dims: dict[str, int], rl: RLConfig,
                 encoder: Encoder | None, threads: int,
                 options: ContextOptions = DEFAULT_CONTEXT) -> None:
        torch.set_num_threads(threads)
        self.spec, self.encoder = spec, encoder
        ac = ActorCritic.from_dims(dims, rl)
        context = make_context(spec.num_envs, encoder, options)
        self.worker = RolloutWorker(spec, ac, context, track_norm=True)

    def open_segment(self, generation: int, encoder_hash: str | None) -> SegmentPaths:
        return self.worker.open_segment(generation, encoder_hash)

    def collect(self, generation: int, policy: dict[str, torch.Tensor],
                encoder: dict[str, torch.Tensor] | None) -> Iterator[int | WorkerEpoch]:
        """Load the broadcast weights, then roll out one epoch (streamed to the learner)."""
        # Sampled actions depend on (seed, epoch, first env) alone, not on this actor's past:
        # a run is reproducible for a given --workers, and no two workers share draws.
        entropy = (self.spec.seed, generation, self.spec.first_env)
        torch.manual_seed(int(np.random.SeedSequence(entropy).generate_state(1)[0]))
        self.worker.stepper.ac.load_state_dict(policy)
        if encoder is not None and self.encoder is not None:
            self.encoder.load_state_dict(encoder)
            self.encoder.eval()
            self.worker.stepper.context.refresh()
        yield from self.worker.collect(generation)

    def close(self) -> None:
        self.worker.close()


class RayRollouts:
    """Rollout workers as Ray actors (``costar-finetune --backend ray --workers N``).

    Args:
        specs: one per worker (``worker_specs``); their ``store`` must be absolute.
        ac: the learner's policy; its weights are broadcast each epoch and its normaliser
            receives the workers' statistics.
        encoder: the learner's encoder (COSTAR) or None (τ context).
        rl: network shapes, for the actors' policy copies.
        threads: torch threads per actor.
        address: ``--address`` (empty: ``RAY_ADDRESS`` or a private loopback instance).
    """

    def __init__(self, specs: Sequence[WorkerSpec], ac: ActorCritic, encoder: Any | None,
                 rl: RLConfig, threads: int, address: str,
                 options: ContextOptions = DEFAULT_CONTEXT) -> None:
        private = is_private(address)
        self.ray = ray = import_ray(private)
        self.ac, self.encoder = ac, encoder
        self._started = connect(ray, address, private, len(specs))
        self._encoder_dirty = False  # the actors start with the encoder as it is now
        dims = ac.dims
        actor = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_RolloutActor)
        self.actors = [actor.remote(spec, dims, rl, encoder, threads, options)
                       for spec in specs]

    def _lost(self, worker: int, generation: int,
              error: BaseException) -> RolloutWorkerLostError:
        return RolloutWorkerLostError(f"rollout worker {worker} of {len(self.actors)} lost in "
                                      f"epoch {generation} ({first_line(error)})")

    def collect(self, generation: int, encoder_hash: str | None,
                on_open: Callable[[list[SegmentPaths]], None],
                progress: StepObserver) -> EpochRollouts:
        ray = self.ray
        opening = [a.open_segment.remote(generation, encoder_hash) for a in self.actors]
        on_open([self._get(ref, w, generation) for w, ref in enumerate(opening)])
        policy = ray.put(self.ac.state_dict())
        encoder = (ray.put(self.encoder.state_dict())
                   if self._encoder_dirty and self.encoder is not None else None)
        streams = {a.collect.remote(generation, policy, encoder): w
                   for w, a in enumerate(self.actors)}
        results: dict[int, WorkerEpoch] = {}
        while streams:
            ready, _ = ray.wait(list(streams), num_returns=1)
            for stream in ready:
                try:
                    item = self._get(next(stream), streams[stream], generation)
                except StopIteration:
                    del streams[stream]
                    continue
                if isinstance(item, WorkerEpoch):
                    results[streams[stream]] = item
                else:
                    progress.advance(item)
        self._encoder_dirty = False
        parts = [results[w] for w in range(len(self.actors))]
        for part in parts:
            if part.norm is not None:
                self.ac.norm.merge(part.norm)
        return EpochRollouts.gather(parts)

    def _get(self, ref: Any, worker: int, generation: int) -> Any:
        """``ray.get`` with Ray's errors turned into one line naming the worker."""
        ray = self.ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as error:  # raised by costar code in the worker
            raise RuntimeError(f"rollout worker {worker}: {first_line(error.cause)}") from None
        except ray.exceptions.RayError as error:  # process, node or object lost
            raise self._lost(worker, generation, error) from None

    def encoder_changed(self) -> None:
        self._encoder_dirty = True  # broadcast with the next epoch's policy

    def close(self) -> None:
        """Close the actors' envs (briefly waited for), end the actors, and shut down a Ray
        instance this run started. A run that failed kills the actors as they are: their
        ``.partial`` segments stay for ``--resume`` to remove (or ``costar-data recover``)."""
        ray = self.ray
        try:
            ray.wait([a.close.remote() for a in self.actors], num_returns=len(self.actors),
                     timeout=_CLOSE_GRACE_S)
        finally:
            for a in self.actors:
                ray.kill(a)
            if self._started:
                ray.shutdown()
