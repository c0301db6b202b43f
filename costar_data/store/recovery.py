"""Salvaging ``.partial`` segments left by crashed writers (and closed segments cut short).

A partial file has no summary or index, so it is read front to back without seeking, stopping at
the first record that is cut off or fails its CRC. Every whole episode (its EpisodeSummary and
TransitionBlocks covering all its steps) is rewritten into a normal closed segment of the same
name; the damaged original is moved to ``segments/.recovered/`` and never deleted. A partial still
locked by a live writer is left alone.
"""

from __future__ import annotations

import fcntl
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Chunk, Header, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from costar_data.store.catalog import scan_segment, segment_names
from costar_data.store.errors import StoreError
from costar_data.store.records import EpisodeData, EpisodeSummary, TransitionBlock
from costar_data.store.segment import READ_ERRORS
from costar_data.store.writer import (
    PARTIAL_SUFFIX,
    PROFILE,
    SEGMENT_METADATA,
    SEGMENT_SUFFIX,
    TASK_METADATA,
    SegmentWriter,
    library_version,
)
from costar_data.tasks import TaskSpec

RECOVERED_DIR = ".recovered"


@dataclass
class RecoveryResult:
    """What happened to one partial segment."""

    partial: Path  # the .partial file as found
    kept: int  # whole episodes rewritten into `segment`
    # episodes seen incomplete, plus one for a damaged chunk: exact when `unread_bytes` is 0,
    # otherwise a lower bound (the unreadable tail may have held any number of episodes)
    lost: int
    stopped: str  # where and why reading stopped ('end of file' when nothing was cut off)
    segment: Path | None = None  # the new closed segment (None when nothing was kept)
    moved_to: Path | None = None  # where the original now lies (None when it was in use)
    in_use: bool = False  # still locked by a live writer: left untouched
    unread_bytes: int = 0  # bytes after the point where reading stopped (0: read to the end)


def partial_in_use(path: Path) -> bool:
    """True while a live writer holds ``path``'s lock (the writer flocks its .partial)."""
    with open(path, "rb") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
    return False


def recover_store(segments_dir: Path) -> list[RecoveryResult]:
    """Recover every ``.partial`` that no live writer holds, and every closed segment whose
    footer or summary cannot be read (a truncated copy, say): both are salvaged the same way."""
    targets = sorted(segments_dir.glob("*" + PARTIAL_SUFFIX))
    for name in segment_names(segments_dir):
        try:
            scan_segment(segments_dir / name)  # what the catalog reads: anything it refuses
        except StoreError:
            targets.append(segments_dir / name)
    return [recover_partial(p) for p in targets]


def recover_partial(partial: Path) -> RecoveryResult:
    """Salvage one partial (or damaged closed) segment; see the module docstring."""
    stem = partial.name.removesuffix(PARTIAL_SUFFIX).removesuffix(SEGMENT_SUFFIX)
    final = partial.with_name(stem + SEGMENT_SUFFIX)
    with open(partial, "rb") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return RecoveryResult(partial, 0, 0, "in use by a live writer", in_use=True)
        moved = _move_aside(partial)
        if final.exists():  # renamed before a crash in an earlier recovery: already salvaged
            return RecoveryResult(partial, 0, 0, f"{final.name} already exists",
                                  moved_to=moved)
        salvage = _Salvage(f)
        writer: SegmentWriter | None = None
        kept = 0
        for header, episode in salvage.episodes():
            if writer is None:
                meta = dict(header)
                meta.update(recovered_from=partial.name,
                            recovered_at=datetime.now(UTC).isoformat(timespec="seconds"),
                            recovered_by=f"costar_data {library_version('costar_data')}")
                writer = SegmentWriter(final, salvage.tasks.values(), meta,
                                       steps_channel=meta.get("steps_channel") == "true")
            writer.write_episode(episode)
            kept += 1
        segment = writer.close() if writer is not None else None
    return RecoveryResult(partial, kept, salvage.lost, salvage.stopped, segment, moved,
                          unread_bytes=salvage.unread_bytes)


def _move_aside(partial: Path) -> Path:
    aside = partial.parent / RECOVERED_DIR
    aside.mkdir(exist_ok=True)
    target = aside / partial.name
    n = 1
    while target.exists():
        target = aside / f"{partial.name}.{n}"
        n += 1
    partial.rename(target)
    return target


class _Salvage:
    """Front-to-back reader of a partial segment that yields whole episodes as it finds them."""

    def __init__(self, file: BinaryIO) -> None:
        self._file = file
        self.tasks: dict[str, TaskSpec] = {}
        self.lost = 0
        self.stopped = "end of file"
        self.unread_bytes = 0
        self._segment: dict[str, str] | None = None
        self._topics: dict[int, str] = {}
        self._pending: dict[tuple[str, int], tuple[EpisodeSummary | None,
                                                   list[TransitionBlock]]] = {}

    def episodes(self) -> Iterator[tuple[dict[str, str], EpisodeData]]:
        self._file.seek(0)
        records = StreamReader(self._file, emit_chunks=True).records
        while True:
            offset = self._file.tell()
            try:
                record = next(records)
                if isinstance(record, Header) and record.profile != PROFILE:
                    raise StoreError(f"MCAP profile {record.profile!r}, expected {PROFILE!r}")
                if isinstance(record, Metadata):
                    self._metadata(record)
                if not isinstance(record, Chunk):
                    continue
                contents = breakup_chunk(record, validate_crc=True)
                self._chunk(contents)
            except StopIteration:
                break
            except (StoreError, *READ_ERRORS) as exc:
                self.stopped = f"stopped at byte {offset}: {_describe(exc)}"
                self.unread_bytes = max(0, _size(self._file) - offset)
                self.lost += 1 if self.unread_bytes else 0
                break
            if self._segment is None:
                self.stopped = f"stopped at byte {offset}: chunk before the costar.segment record"
                break
            yield from self._complete(self._segment)
        self.lost += len(self._pending)

    def _metadata(self, record: Metadata) -> None:
        if record.name == SEGMENT_METADATA:
            self._segment = record.metadata
        elif record.name == TASK_METADATA:
            task = TaskSpec.from_id(record.metadata["id"])
            self.tasks[task.id] = task

    def _chunk(self, contents: list[object]) -> None:
        for item in contents:
            if isinstance(item, Channel):
                self._topics[item.id] = item.topic
            elif isinstance(item, Message):
                _, _, task_id, kind = self._topics[item.channel_id].split("/")
                if kind == "episodes":
                    summary = EpisodeSummary.decode(item.data)
                    _, blocks = self._pending.get((task_id, summary.episode_id), (None, []))
                    self._pending[(task_id, summary.episode_id)] = (summary, blocks)
                elif kind == "transitions":
                    block = TransitionBlock.decode(item.data)
                    summary, blocks = self._pending.setdefault((task_id, block.episode_id),
                                                               (None, []))
                    blocks.append(block)

    def _complete(self, header: dict[str, str]
                  ) -> Iterator[tuple[dict[str, str], EpisodeData]]:
        for key, (summary, blocks) in list(self._pending.items()):
            if summary is not None and sum(b.steps for b in blocks) == summary.length:
                del self._pending[key]
                yield header, EpisodeData.from_blocks(key[0], summary, blocks)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, EndOfFile | struct.error):
        return "file ends mid-record (truncated)"
    return str(exc) or type(exc).__name__


def _size(file: BinaryIO) -> int:
    here = file.tell()
    end = file.seek(0, 2)
    file.seek(here)
    return end
