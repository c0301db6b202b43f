"""Run checkpoints and the bookkeeping that lets ``--resume`` neither lose nor duplicate episodes.

Each epoch writes its episodes into new store segments, one per rollout worker. Before the first
episode, the run records those segments' paths in ``pending.json``; after the epoch they are
closed, then the checkpoint lists them among the completed segments. On resume, a pending segment
the checkpoint does not list belongs to the epoch that was killed: its closed file or ``.partial``
is removed (so ``costar-data recover`` cannot resurrect it either), and that epoch is run again
from the checkpoint. Episodes of completed epochs are never touched; a run killed between
creating a writer and recording it can only leave a ``.partial`` with no episode in it.
"""

from __future__ import annotations

import fcntl
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

# 2: per-task constraint state (RecentEpisodes by task, one CUP multiplier per task, CRPO sample
# counts) and RLConfig's center_cost_adv; a costar-run/1 run cannot be resumed or evaluated.
FORMAT = "costar-run/2"
LEGACY_FORMAT = "costar-run/1"
CHECKPOINT_NAME = "checkpoint.pt"
PENDING_NAME = "pending.json"
LOCK_NAME = "run.lock"
SNAPSHOT_DIR = "snapshots"
SNAPSHOT_FORMAT = "costar-snapshot/1"


class RunCheckpointError(Exception):
    """A run checkpoint is missing, damaged or does not fit the run resuming it."""


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _save(path: Path, payload: dict[str, Any]) -> Path:
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    _atomic_write(path, buffer.getvalue())
    return path


def _load(path: Path, what: str) -> Any:
    """``torch.load`` with ``weights_only`` (nothing in the file can run code); damaged bytes
    are one ``RunCheckpointError`` naming the file and ``what`` it should be."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many kinds on damaged bytes
        raise RunCheckpointError(f"{path}: damaged {what} ({type(error).__name__})") from None


def save_checkpoint(out: Path, payload: dict[str, Any]) -> Path:
    """Write ``out/checkpoint.pt`` atomically (a kill leaves the previous one intact)."""
    return _save(out / CHECKPOINT_NAME, {"format": FORMAT, **payload})


def save_snapshot(out: Path, epoch: int, env_steps: int, policy: dict[str, Any],
                  encoder_hash: str | None) -> Path:
    """Keep epoch ``epoch``'s policy weights as ``out/snapshots/epoch_NNNN.pt`` (atomic).

    A snapshot holds only what acting needs beyond the run's checkpoint (its config and sizes):
    the policy and normaliser, and which encoder z came from.
    """
    folder = out / SNAPSHOT_DIR
    folder.mkdir(exist_ok=True)
    return _save(folder / f"epoch_{epoch:04d}.pt",
                 {"format": SNAPSHOT_FORMAT, "epoch": epoch, "env_steps": env_steps,
                  "policy": policy, "encoder_hash": encoder_hash})


def load_snapshot(path: Path) -> dict[str, Any]:
    """Read a policy snapshot written by ``save_snapshot``."""
    payload = _load(path, "policy snapshot")
    found = payload.get("format") if isinstance(payload, dict) else None
    if found != SNAPSHOT_FORMAT:
        raise RunCheckpointError(f"{path}: not a {SNAPSHOT_FORMAT} policy snapshot "
                                 f"(format {found!r})")
    return payload


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a run checkpoint (``weights_only``: nothing in it can run code)."""
    if not path.is_file():
        raise RunCheckpointError(f"{path}: no run checkpoint (expected a costar-finetune run)")
    payload = _load(path, "run checkpoint")
    found = payload.get("format") if isinstance(payload, dict) else None
    if found == LEGACY_FORMAT and _has_per_task_state(payload):
        return payload | {"format": FORMAT}
    if found != FORMAT:
        raise RunCheckpointError(f"{path}: not a {FORMAT} checkpoint (format {found!r}; "
                                 f"costar-run/1 runs predate per-task constraints: train again)")
    return payload


def _has_per_task_state(payload: dict[str, Any]) -> bool:
    """A costar-run/1 file written after per-task constraints landed (the format was bumped
    later, in c99fd54) holds exactly costar-run/2's payload: per-task episode costs and
    ``center_cost_adv``; it is read as /2. One from before lacks them and is refused."""
    recent, config = payload.get("recent"), payload.get("config")
    rl = config.get("rl") if isinstance(config, dict) else None
    return (isinstance(recent, dict) and "by_task" in recent
            and isinstance(rl, dict) and "center_cost_adv" in rl)


def mark_pending(out: Path, segments: Sequence[tuple[str | Path, str | Path]]) -> None:
    """Record the segments the current epoch is writing: (final, ``.partial``) path pairs."""
    rows = [{"segment": str(segment), "partial": str(partial)} for segment, partial in segments]
    _atomic_write(out / PENDING_NAME, json.dumps({"segments": rows}).encode())


def lock_run(out: Path) -> io.BufferedWriter:
    """Hold ``out/run.lock`` (an exclusive ``flock``, released when the file closes or the
    process dies) for as long as a run writes to ``out``.

    Between epochs no segment is pending, so without this a second ``costar-finetune --resume``
    on the same directory would resume from the same checkpoint beside the live run, and both
    would append epochs to one progress.csv and store.

    Raises:
        RunCheckpointError: another live process holds the lock.
    """
    handle = (out / LOCK_NAME).open("ab")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise RunCheckpointError(f"{out}: another costar-finetune is running in this run "
                                 f"directory; stop it first or choose another --out") from None
    return handle


def _remove_unlocked(partial: Path) -> None:
    with partial.open("rb") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunCheckpointError(
                f"{partial}: still being written by a live run; stop it before --resume"
            ) from None
    partial.unlink()


def discard_unfinished(out: Path, completed: set[str], store: Path | None = None) -> list[Path]:
    """Remove the killed epoch's segments, if any; returns what was removed. With ``store``,
    they are looked for by name in its segments folder, wherever the record says they were
    written: a run moved with its store must not touch the old location, which may be a copy.

    Raises:
        RunCheckpointError: a pending segment is still being written (a live run holds its
            lock), so this run must not resume on top of it.
    """
    pending_path = out / PENDING_NAME
    if not pending_path.is_file():
        return []
    removed = []
    for row in json.loads(pending_path.read_text())["segments"]:
        segment, partial = Path(row["segment"]), Path(row["partial"])
        if store is not None:
            segment, partial = (store / "segments" / p.name for p in (segment, partial))
        if segment.name in completed:
            continue
        if partial.exists():
            _remove_unlocked(partial)
            removed.append(partial)
        if segment.exists():
            segment.unlink()
            removed.append(segment)
    pending_path.unlink()
    return removed
