"""Collection on a Ray cluster: the local backend's worker loop, run as Ray generator tasks.

Each of the recipe's workers is one Ray task that runs :func:`collect_jobs` (the very function a
local worker process runs) on its share of the (task, episode) jobs and streams each episode's
result back as soon as it is written, so the driver's one progress bar and summary cover every
worker. Each task opens its own segment writer, so the store must live on a filesystem that every
node mounts at the same path; segment names carry host and pid, so writers never collide.

Tasks are never retried (``max_retries=0``): a re-run would write its finished episodes a second
time. A worker whose process, node or connection dies is reported as lost while the others run to
the end (:class:`WorkersLostError`); its ``.partial`` segment keeps every episode it finished.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from typing import Any

from costar_data.cluster import connect, first_line, import_ray, is_private
from costar_data.collect.recipe import Recipe
from costar_data.collect.worker import (
    EpisodeResult,
    WorkersLostError,
    collect_jobs,
    worker_shares,
)
from costar_data.store import Store

# Seconds cancelled workers get to close their segments before a private instance shuts down.
_CANCEL_GRACE_S = 30.0


def collect_ray(recipe: Recipe, jobs: list[tuple[int, int]]) -> Iterator[EpisodeResult]:
    """Join the cluster (or start a private instance) now, then return an iterator that runs
    ``jobs`` of ``recipe`` as Ray tasks, yielding each episode as soon as it is stored.

    Raises:
        RuntimeError: Ray is missing or unreachable (at once, before any episode), or a worker
            failed in costar code (its one-line message, as the local backend reports it; the
            other workers are cancelled).
        WorkersLostError: at the end, when workers died mid-run and the others finished.
    """
    private = is_private(recipe.address)
    ray = import_ray(private)
    # Workers on other nodes resolve the store path there: make it absolute on the driver.
    recipe = replace(recipe, store=str(recipe.store_path.resolve()))
    shares = worker_shares(recipe, jobs)
    started = connect(ray, recipe.address, private, len(shares))
    try:
        Store(recipe.store_path, create=True)  # fail here, not in every worker, on a bad path
    except BaseException:
        _stop(ray, {}, started)
        raise
    return _stream(ray, recipe, shares, started)


def _stream(ray: Any, recipe: Recipe, shares: list[list[tuple[int, int]]], started: bool
            ) -> Iterator[EpisodeResult]:
    running: dict[Any, int] = {}  # generator of each running worker → its index
    lost: list[str] = []
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(collect_jobs)
        running = {remote.remote(recipe, share): w for w, share in enumerate(shares)}
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            for generator in ready:
                try:
                    yield ray.get(next(generator))
                except StopIteration:
                    del running[generator]
                except ray.exceptions.RayTaskError as error:  # raised by costar code: fatal
                    raise RuntimeError(first_line(error.cause)) from None
                except ray.exceptions.RayError as error:  # process, node or object lost
                    lost.append(f"worker {running.pop(generator)}: {first_line(error)}")
    finally:
        _stop(ray, running, started)
    if lost:
        raise WorkersLostError(lost, len(shares))


def _stop(ray: Any, running: dict[Any, int], started: bool) -> None:
    """Cancel workers still running (an error or interrupt ended the run), let them close their
    segments with the episodes they finished, and shut down a Ray instance this run started."""
    for generator in running:
        ray.cancel(generator)
    if running:
        ray.wait([generator.completed() for generator in running], num_returns=len(running),
                 timeout=_CANCEL_GRACE_S)
    if started:
        ray.shutdown()
