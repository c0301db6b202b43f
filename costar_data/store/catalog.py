"""The catalog: a derived, rebuildable index of every episode in a store (``catalog.parquet``).

It is built from the segments' summary sections, metadata and the EpisodeSummary message at the
head of each chunk, and is never the only copy of anything: a missing, stale or corrupt catalog is
rebuilt, and only segments whose name, size or mtime changed are scanned again.

A closed segment that cannot be indexed (truncated, bad CRC, ...) stops the load with one line
naming it and the two ways on: ``costar-data recover`` (salvages its whole episodes, sets the file
aside) or ``skip_damaged=True``, which leaves it out and lists it in ``Catalog.damaged``.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from costar_data.store.errors import CorruptSegmentError, DimensionError, StoreError
from costar_data.store.records import EpisodeSummary
from costar_data.store.segment import SegmentFile
from costar_data.store.writer import PARTIAL_SUFFIX, SEGMENT_SUFFIX
from costar_data.tasks import TaskSpec

CATALOG_FILE = "catalog.parquet"
SEGMENTS_DIR = "segments"
_SEGMENTS_KEY = b"costar.segments"

# One row per episode; `row` (its position in the whole table) is added when the catalog loads.
CATALOG_SCHEMA = pa.schema([
    ("segment", pa.string()),  # segment file name under segments/
    ("task", pa.string()),  # task id
    ("episode", pa.int64()),  # episode id within the segment
    ("steps", pa.int64()),
    ("return", pa.float64()),
    ("cost", pa.float64()),
    ("threshold", pa.float64()),  # τ
    ("violated", pa.bool_()),  # cost > τ
    ("policy", pa.string()),
    ("generation", pa.int64()),
    ("encoder_hash", pa.string()),  # from costar.segment, '' for offline data
    ("env", pa.string()),
    ("obs_dim", pa.int32()),
    ("act_dim", pa.int32()),
    ("chunk_offset", pa.int64()),  # byte offset of the episode's chunk in the segment
    ("chunk_length", pa.int64()),  # bytes of that chunk (what a read of the episode costs)
])


@dataclass(frozen=True)
class SegmentEntry:
    """What the catalog remembers of one segment, keyed by its name."""

    size: int
    mtime_ns: int
    tasks: tuple[str, ...]  # task ids declared by its costar.task records
    metadata: dict[str, str]  # its costar.segment record


@dataclass
class Catalog:
    """Episode rows (sorted by segment name, then episode id) and the segments they come from."""

    table: pa.Table
    segments: dict[str, SegmentEntry]
    # segments left out because they cannot be read (name -> problem); only with skip_damaged
    damaged: dict[str, str] = field(default_factory=dict)

    def tasks(self) -> list[TaskSpec]:
        ids = {t for entry in self.segments.values() for t in entry.tasks}
        return [TaskSpec.from_id(t) for t in sorted(ids)]


def segment_names(segments_dir: Path) -> dict[str, tuple[int, int]]:
    """Closed segments (name -> (size, mtime_ns)); ``.partial`` and hidden files are ignored."""
    out = {}
    for entry in sorted(os.scandir(segments_dir), key=lambda e: e.name):
        if entry.name.endswith(SEGMENT_SUFFIX) and not entry.name.startswith("."):
            stat = entry.stat()
            out[entry.name] = (stat.st_size, stat.st_mtime_ns)
    return out


def partial_names(segments_dir: Path) -> dict[str, int]:
    """Unfinished ``.partial`` segments (name -> size in bytes): being written, or left by a
    writer that stopped; the catalog never reads them."""
    return {p.name: p.stat().st_size for p in sorted(segments_dir.glob("*" + PARTIAL_SUFFIX))
            if not p.name.startswith(".")}


def damaged_hint(root: Path) -> str:
    """What to do about a damaged segment, for the end of its one-line error."""
    return (f"`costar-data recover {root}` salvages its whole episodes and moves the file to "
            f"segments/.recovered/; or open the store with skip_damaged=True to go on without it")


def scan_segment(path: Path) -> tuple[SegmentEntry, list[dict[str, object]]]:
    """Read one segment's summary, metadata and per-episode summaries into catalog rows."""
    stat = path.stat()
    with SegmentFile(path) as seg:
        meta = seg.segment_metadata
        episode_channels = {c.task_id: c.id for c in seg.channels.values() if c.kind == "episodes"}
        dims = {c.task_id: (c.obs_dim, c.act_dim) for c in seg.channels.values()}
        rows: list[dict[str, object]] = []
        for index in seg.summary.chunk_indexes:
            task = seg.chunk_task(index)
            if task not in episode_channels:
                raise CorruptSegmentError(f"chunk at byte {index.chunk_start_offset} of {task} "
                                          f"has no episodes channel", path)
            try:
                summary = EpisodeSummary.decode(
                    seg.read_chunk_head(index, {episode_channels[task]}))
            except StoreError as exc:
                raise exc.at(path) from None
            rows.append({
                "segment": path.name, "task": task, "episode": summary.episode_id,
                "steps": summary.length, "return": summary.return_, "cost": summary.cost,
                "threshold": summary.threshold, "violated": summary.violated,
                "policy": summary.policy, "generation": summary.generation,
                "encoder_hash": meta.get("encoder_hash", ""), "env": seg.tasks[task].env,
                "obs_dim": dims[task][0], "act_dim": dims[task][1],
                "chunk_offset": index.chunk_start_offset, "chunk_length": index.chunk_length,
            })
        stats = seg.summary.statistics
        counted = 0 if stats is None else sum(stats.channel_message_counts.get(c, 0)
                                              for c in episode_channels.values())
        if counted != len(rows):
            raise CorruptSegmentError(f"statistics count {counted} episode summaries, chunk "
                                      f"indexes {len(rows)} chunks", path)
        entry = SegmentEntry(stat.st_size, stat.st_mtime_ns, tuple(sorted(seg.tasks)), meta)
    return entry, rows


def _read_cached(path: Path) -> tuple[dict[str, SegmentEntry], dict[str, pa.Table]]:
    """The last catalog, per segment; anything unreadable counts as no catalog at all."""
    try:
        table = pq.read_table(path)
        raw = json.loads(table.schema.metadata[_SEGMENTS_KEY])
        entries = {name: SegmentEntry(e["size"], e["mtime_ns"], tuple(e["tasks"]), e["metadata"])
                   for name, e in raw.items()}
        table = table.select(CATALOG_SCHEMA.names).cast(CATALOG_SCHEMA)
    except (OSError, KeyError, TypeError, ValueError, pa.ArrowException):
        return {}, {}
    return entries, _split(table)


def _write(path: Path, table: pa.Table, entries: dict[str, SegmentEntry]) -> None:
    """Write the catalog atomically; a read-only store just keeps it in memory."""
    meta = {name: {"size": e.size, "mtime_ns": e.mtime_ns, "tasks": list(e.tasks),
                   "metadata": e.metadata} for name, e in entries.items()}
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        pq.write_table(table.replace_schema_metadata({_SEGMENTS_KEY: json.dumps(meta)}), tmp)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)


def load_catalog(root: Path, previous: Catalog | None = None,
                 skip_damaged: bool = False) -> Catalog:
    """The up-to-date catalog of the store at ``root``, rescanning only changed segments.

    Args:
        root: the store directory.
        previous: a catalog held in memory from an earlier call (saves re-reading the file).
        skip_damaged: leave unreadable segments out (listed in ``Catalog.damaged``) instead of
            raising.

    Raises:
        StoreError: a segment is unreadable (naming it and what to do), unless
            ``skip_damaged``; or one env has two observation sizes.
    """
    on_disk = segment_names(root / SEGMENTS_DIR)
    if previous is not None:
        entries, tables = dict(previous.segments), _split(previous.table)
    else:
        entries, tables = _read_cached(root / CATALOG_FILE)
    changed = False
    for name in list(entries):
        if name not in on_disk or on_disk[name] != (entries[name].size, entries[name].mtime_ns):
            del entries[name]
            tables.pop(name, None)
            changed = True
    damaged: dict[str, str] = {}
    for name in on_disk:
        if name not in entries:
            try:
                entry, rows = scan_segment(root / SEGMENTS_DIR / name)
            except StoreError as exc:
                if not skip_damaged:
                    raise type(exc)(f"{exc.problem}; {damaged_hint(root)}",
                                    exc.path or root / SEGMENTS_DIR / name) from None
                damaged[name] = exc.problem
                continue
            entries[name] = entry
            tables[name] = pa.Table.from_pylist(rows, schema=CATALOG_SCHEMA)
            changed = True
    on_disk = {name: stat for name, stat in on_disk.items() if name not in damaged}
    entries = {name: entries[name] for name in on_disk}
    parts = [tables.get(name, CATALOG_SCHEMA.empty_table()) for name in on_disk]
    table = pa.concat_tables(parts) if parts else CATALOG_SCHEMA.empty_table()
    _check_dims(root, table)
    if changed or not (root / CATALOG_FILE).exists():
        _write(root / CATALOG_FILE, table, entries)
    return Catalog(table.select(CATALOG_SCHEMA.names), entries, damaged)


def _split(table: pa.Table) -> dict[str, pa.Table]:
    """Rows of ``table`` per segment name."""
    names = table.column("segment").to_pylist()
    spans: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        spans.setdefault(name, []).append(i)
    return {name: table.take(rows) for name, rows in spans.items()}


def _check_dims(root: Path, table: pa.Table) -> None:
    """One env, one observation and action size, across every segment of the store."""
    seen: dict[str, tuple[int, int, str]] = {}
    columns = [table.column(c).to_pylist() for c in ("env", "obs_dim", "act_dim", "segment")]
    for env, obs_dim, act_dim, segment in zip(*columns, strict=True):
        first = seen.setdefault(env, (obs_dim, act_dim, segment))
        if first[:2] != (obs_dim, act_dim):
            raise DimensionError(
                f"{env} episodes have obs_dim {obs_dim}, act_dim {act_dim} here but obs_dim "
                f"{first[0]}, act_dim {first[1]} in {first[2]}; one env must keep one size",
                root / SEGMENTS_DIR / segment)
