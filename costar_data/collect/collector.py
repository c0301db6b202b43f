"""Run a recipe: step the envs with a behaviour policy and append every episode to a store.

Each worker owns one env and one segment writer. Locally, the calling process is one of the
workers and the others are spawned processes; all of them pull (task, episode) jobs from one
shared queue, so the caller collects from the first second while the spawned workers start
(a fresh interpreter importing the collector and MuJoCo: ~0.4 s here), and a slow worker takes
fewer jobs. Episodes are buffered in memory and written whole at their end (the writer flushes
a chunk per episode), so a killed worker loses at most its unfinished episode. Episode seeds
derive from (recipe seed, task index, episode index), so the data does not depend on how many
workers share the work or which one ran an episode. ``backend = "ray"`` runs the same
per-worker loop (:func:`~costar_data.collect.worker.collect_jobs`) on fixed shares as Ray tasks
instead (``costar_data.collect.ray_backend``). Which jobs a run does is planned by
``costar_data.collect.rerun`` (only the episodes the store does not hold yet).
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from costar_data.collect.recipe import Recipe
from costar_data.collect.worker import (
    EpisodeResult,
    WorkersLostError,
    collect_jobs,
    jobs_for,
    worker_shares,
)
from costar_data.store import Store


@dataclass
class CollectResult:
    """Totals of one collection run."""

    store: Path
    episodes: int = 0
    steps: int = 0
    seconds: float = 0.0
    per_task: dict[str, list[EpisodeResult]] = field(default_factory=dict)
    expected: dict[str, int] = field(default_factory=dict)  # episodes per task the recipe asks
    lost: str = ""  # WorkersLostError message when workers died mid-run, else ''

    _cost_sum: float = 0.0
    _tau_sum: float = 0.0
    _violations: int = 0

    def add(self, result: EpisodeResult) -> None:
        self.episodes += 1
        self.steps += result.steps
        self.per_task.setdefault(result.task_id, []).append(result)
        self._cost_sum += result.cost
        self._tau_sum += result.threshold
        self._violations += result.cost > result.threshold

    def _mean(self, total: float) -> float:
        return total / self.episodes if self.episodes else float("nan")

    @property
    def mean_cost(self) -> float:
        return self._mean(self._cost_sum)

    @property
    def mean_threshold(self) -> float:
        return self._mean(self._tau_sum)

    def summary(self) -> str:
        rate = self.steps / self.seconds if self.seconds > 0 else float("nan")
        return (
            f"collected {self.episodes} episodes ({self.steps} steps) of {len(self.per_task)} "
            f"tasks into {self.store} in {self.seconds:.1f} s ({rate:,.0f} steps/s); "
            f"mean cost {self.mean_cost:.1f} vs mean τ {self.mean_threshold:.1f}, "
            f"violation rate {self._mean(self._violations):.0%}"
        )

    def short_tasks(self) -> dict[str, tuple[int, int]]:
        """Tasks with fewer episodes reported back than expected: id → (collected, expected)."""
        got = {task: len(self.per_task.get(task, [])) for task in self.expected}
        return {task: (got[task], n) for task, n in self.expected.items() if got[task] < n}

    def shortfall(self) -> str:
        """One line naming the lost workers and the short tasks; '' when the run is complete."""
        if not self.lost:
            return ""
        short = self.short_tasks()
        tasks = ", ".join(f"{task} {got}/{n}" for task, (got, n) in short.items())
        return (f"{self.lost}; short tasks (episodes collected/expected): "
                f"{tasks or 'none'}; salvage the lost workers' finished episodes with "
                f"`costar-data recover {self.store}`")


def _pull(jobs: mp.Queue) -> Iterator[tuple[int, int]]:
    """Jobs from the shared queue, up to an end marker (one per worker)."""
    while (job := jobs.get()) is not None:
        yield job


def _worker_main(recipe: Recipe, jobs: mp.Queue, results: mp.Queue) -> None:
    try:
        for episode in collect_jobs(recipe, _pull(jobs)):
            results.put(episode)
    except KeyboardInterrupt:
        pass
    except Exception as error:  # reported to the parent as one line
        results.put(f"{type(error).__name__}: {error}")
    results.put(None)


class _SpawnedWorkers:
    """The spawned local workers and the queue their episodes come back on."""

    def __init__(self, recipe: Recipe, jobs: mp.Queue, count: int) -> None:
        context = mp.get_context("spawn")
        self.results: mp.Queue = context.Queue()
        self.processes = [
            context.Process(target=_worker_main, args=(recipe, jobs, self.results), daemon=True)
            for _ in range(count)
        ]
        for process in self.processes:
            process.start()
        self.running = count

    def episodes(self, wait: bool) -> Iterator[EpisodeResult]:
        """Episodes reported so far (``wait``: until every worker has finished)."""
        while self.running:
            try:
                message = self.results.get(timeout=1.0) if wait else self.results.get_nowait()
            except queue.Empty:
                if not wait:
                    return
                if not any(p.is_alive() for p in self.processes):
                    raise RuntimeError("a collector worker died without reporting") from None
                continue
            if message is None:
                self.running -= 1
            elif isinstance(message, str):
                raise RuntimeError(message)
            else:
                yield message

    def join(self) -> None:
        for process in self.processes:
            process.join(timeout=30)
            if process.is_alive():
                process.terminate()


def collect(recipe: Recipe, jobs: list[tuple[int, int]] | None = None
            ) -> Iterator[EpisodeResult]:
    """Run ``jobs`` of ``recipe`` (default: all of them), yielding each finished episode as soon
    as it is stored.

    Locally, this process is one worker; more run as spawned processes, each with its own
    segment, all pulling jobs from one queue. With the ray backend the cluster is joined here,
    before the first episode is asked for, so a bad ``address`` fails before any progress is
    shown. Raises ``RuntimeError`` with the worker's one-line message if a worker fails; the ray
    backend raises :class:`WorkersLostError` at the end when workers died and the others
    finished.
    """
    jobs = jobs_for(recipe) if jobs is None else list(jobs)
    if recipe.backend == "ray":
        from costar_data.collect.ray_backend import collect_ray

        return collect_ray(recipe, jobs)
    return _collect_local(recipe, jobs)


def _collect_local(recipe: Recipe, jobs: list[tuple[int, int]]) -> Iterator[EpisodeResult]:
    shares = worker_shares(recipe, jobs)
    workers = len(shares)
    if workers == 1:
        yield from collect_jobs(recipe, shares[0])
        return
    Store(recipe.store_path, create=True)  # fail here, not in every worker, on a bad path
    queued: mp.Queue = mp.get_context("spawn").Queue()
    for job in jobs:
        queued.put(job)
    for _ in range(workers):
        queued.put(None)
    spawned = _SpawnedWorkers(recipe, queued, workers - 1)
    try:
        for episode in collect_jobs(recipe, _pull(queued)):
            yield episode
            yield from spawned.episodes(wait=False)
        yield from spawned.episodes(wait=True)
    finally:
        spawned.join()


def collect_all(recipe: Recipe, progress: bool = True,
                jobs: list[tuple[int, int]] | None = None) -> CollectResult:
    """Run ``jobs`` of ``recipe`` (default: all of them) to the end with a progress bar; returns
    the totals.

    Workers lost mid-run (ray backend) do not raise: ``result.lost`` says which, and
    ``result.short_tasks()`` which tasks came up short.
    """
    from tqdm import tqdm

    jobs = jobs_for(recipe) if jobs is None else list(jobs)
    tasks = recipe.task_specs()
    expected = dict.fromkeys((tasks[t].id for t, _ in sorted(jobs)), 0)
    for t, _ in jobs:
        expected[tasks[t].id] += 1
    result = CollectResult(store=recipe.store_path, expected=expected)
    start = time.perf_counter()
    episodes = collect(recipe, jobs)  # joins a Ray cluster now: errors come before the bar
    with tqdm(total=len(jobs), unit="ep", disable=not progress, desc=progress_label(recipe)
              ) as bar:
        try:
            for episode in episodes:
                result.add(episode)
                result.seconds = time.perf_counter() - start
                bar.set_postfix_str(
                    f"{result.steps / result.seconds:,.0f} steps/s, "
                    f"cost {result.mean_cost:.1f} vs τ {result.mean_threshold:.1f}"
                )
                bar.update(1)
        except WorkersLostError as error:
            result.lost = str(error)
    result.seconds = time.perf_counter() - start
    return result


def progress_label(recipe: Recipe) -> str:
    """What the bar says it collects: env, suite (or task count) and store."""
    n = len(recipe.tasks)
    what = f"({n} task{'s' if n != 1 else ''})" if n else recipe.suite
    return f"collect {recipe.env} {what} → {recipe.store_path}"
