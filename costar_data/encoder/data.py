"""The encoder's view of a store: open it, load every task once, fingerprint what was read.

Only the store's public API (``Store(path).tasks()`` / ``.load(task_id, fields)``) is used, plus
the directory layout the store contract fixes (``segments/*.mcap``) for the fingerprint.
"""

from __future__ import annotations

import hashlib
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np
import torch

from costar_data.encoder.errors import EncoderDataError
from costar_data.encoder.features import TOKEN_FIELDS, Normaliser
from costar_data.encoder.windows import WindowSampler
from costar_data.store import Store, StoreError
from costar_data.tasks import TaskSpec


def _data_error(path: Path, error: StoreError) -> EncoderDataError:
    """The store's one-line message, naming the store when the error names no file."""
    return EncoderDataError(str(error) if error.path else f"store {path}: {error}")


def open_store(path: str | Path, skip_damaged: bool = False) -> Store:
    """``Store(path)`` with a one-line ``EncoderDataError`` when it is missing or unreadable
    (``skip_damaged``: without its damaged segments, listed in ``catalog().damaged``)."""
    path = Path(path)
    if not path.is_dir():
        raise EncoderDataError(f"store {path}: no such directory (make one with costar-collect)")
    try:
        store = Store(path, skip_damaged=skip_damaged)
        store.catalog()  # index now: a damaged segment fails here, with its name
        return store
    except StoreError as error:
        raise _data_error(path, error) from None


def load_tasks(
    store: Store, min_tasks: int = 2, segments: Collection[str] | None = None
) -> tuple[list[TaskSpec], list[dict[str, np.ndarray]]]:
    """Every task of ``store`` that has transitions, and those transitions, read once
    (``segments``: only those of these segment files).

    Raises:
        EncoderDataError: unreadable store, fewer than ``min_tasks`` tasks with data, or tasks
            of more than one env (an encoder is per env: token sizes differ).
    """
    try:
        declared = store.tasks()
        with_data = set(store.episodes(segments=segments).column("task").to_pylist())
        tasks = [task for task in declared if task.id in with_data]
        arrays = [store.load(task.id, fields=list(TOKEN_FIELDS), segments=segments)
                  for task in tasks]
    except StoreError as error:
        raise _data_error(store.path, error) from None
    if len(tasks) < min_tasks:
        raise EncoderDataError(
            f"store {store.path}: {len(tasks)} task(s) with episodes; contrastive training needs "
            f"at least {min_tasks} (collect a suite, e.g. costar-collect --suite train)"
        )
    envs = sorted({task.env for task in tasks})
    if len(envs) > 1:
        raise EncoderDataError(
            f"store {store.path}: tasks of several envs ({', '.join(envs)}); an encoder is per env"
        )
    return tasks, arrays


def store_sampler(
    store: Store,
    window: int,
    heldout_fraction: float,
    seed: int,
    normaliser: Normaliser | None = None,
    device: str | torch.device = "cpu",
    tokens: str | None = None,
    labels: str = "recent",
) -> tuple[list[TaskSpec], WindowSampler]:
    """The store's tasks and a window sampler over all of them (what finetuning rebuilds);
    ``tokens`` and ``labels`` as ``WindowSampler`` takes them."""
    tasks, arrays = load_tasks(store)
    sampler = WindowSampler([task.id for task in tasks], arrays, window, heldout_fraction, seed,
                            normaliser, device, tokens=tokens, labels=labels)
    return tasks, sampler


def store_fingerprint(path: str | Path, skip: Collection[str] = ()) -> dict[str, Any]:
    """sha256 over the closed segments' names and sizes (less ``skip``, those left out as
    damaged): which data a checkpoint saw."""
    segments = sorted(s for s in Path(path, "segments").glob("*.mcap") if s.name not in skip)
    digest = hashlib.sha256()
    total = 0
    for segment in segments:
        size = segment.stat().st_size
        digest.update(f"{segment.name}\0{size}\n".encode())
        total += size
    return {"path": str(path), "sha256": digest.hexdigest(), "segments": len(segments),
            "bytes": total}
