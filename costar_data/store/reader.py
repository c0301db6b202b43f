"""``Store``: a directory of segments read as one dataset, and the way to add segments to it.

Every query first refreshes the catalog (a directory listing and a stat per segment; changed
segments are rescanned), so episodes closed by concurrent writers show up on the next call, and
``.partial`` files are never read. Reads go chunk by chunk through the catalog's chunk offsets, so
a per-task read opens only that task's chunks. A damaged closed segment stops every query with one
line naming it, unless the store was opened with ``skip_damaged=True`` (never silently: the
segments left out are in ``store.catalog().damaged``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from costar_data.store.catalog import SEGMENTS_DIR, Catalog, load_catalog
from costar_data.store.errors import (
    NotAStoreError,
    RecordError,
    StoreError,
    UnknownTaskError,
)
from costar_data.store.records import ARRAY_FIELDS, BOOL_FIELDS, EpisodeData, TransitionBlock
from costar_data.store.segment import SegmentFile
from costar_data.store.windows import window_starts
from costar_data.store.writer import (
    MAX_BLOCK_STEPS,
    SegmentWriter,
    new_segment_path,
    segment_metadata,
)
from costar_data.tasks import TaskSpec

_MATRIX = {"obs": "obs_dim", "next_obs": "obs_dim", "action": "act_dim"}


@dataclass
class ReadStats:
    """Cumulative segment-data reads of one Store (chunks and bytes), for tests and benchmarks."""

    chunks: int = 0
    bytes: int = 0


class Store:
    """A trajectory store: ``<path>/segments/*.mcap`` plus a derived ``catalog.parquet``.

    Args:
        path: the store directory.
        create: make the directory (and ``segments/``) if missing.
        skip_damaged: read the store without segments that cannot be indexed (truncated, bad
            CRC, ...) instead of raising; they are listed in ``catalog().damaged``.

    Raises:
        NotAStoreError: ``path`` has no ``segments/`` directory and ``create`` is false.
    """

    def __init__(self, path: str | Path, create: bool = False,
                 skip_damaged: bool = False) -> None:
        self.path = Path(path)
        self.skip_damaged = skip_damaged
        self.segments_dir = self.path / SEGMENTS_DIR
        if create:
            self.segments_dir.mkdir(parents=True, exist_ok=True)
        elif not self.segments_dir.is_dir():
            raise NotAStoreError("not a store: no segments/ directory",
                                 self.path)
        self.read_stats = ReadStats()
        self._catalog: Catalog | None = None

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r})"

    # --- writing ------------------------------------------------------------------------------

    def writer(self, tasks: Iterable[TaskSpec | str], *, policy: str = "", seed: int | None = None,
               recipe: str | None = None, generation: int = 0, encoder_hash: str | None = None,
               steps_channel: bool = False, block_steps: int = MAX_BLOCK_STEPS) -> SegmentWriter:
        """A new segment writer (use as a context manager; closing makes it visible).

        Args:
            tasks: the tasks whose episodes this writer may write.
            policy: name of the collecting policy (``costar.segment`` metadata).
            seed: collection seed, if any.
            recipe: the dataset recipe text or path it was collected from, if any.
            generation: online-loop generation (0 for offline collection).
            encoder_hash: hash of the encoder checkpoint that conditioned the policy, if any.
            steps_channel: also write ``/costar/<task>/steps`` per-step scalars (slower).
            block_steps: most steps per TransitionBlock message.
        """
        meta = segment_metadata(policy=policy, seed=seed, recipe=recipe, generation=generation,
                                encoder_hash=encoder_hash, steps_channel=steps_channel)
        return SegmentWriter(new_segment_path(self.segments_dir), tasks, meta,
                             steps_channel=steps_channel, block_steps=block_steps)

    # --- catalog queries ----------------------------------------------------------------------

    def catalog(self) -> Catalog:
        """The refreshed catalog (rescans segments added or changed since the last call)."""
        self._catalog = load_catalog(self.path, self._catalog, self.skip_damaged)
        return self._catalog

    def tasks(self) -> list[TaskSpec]:
        """Every task declared by a segment of the store, sorted by id."""
        return self.catalog().tasks()

    def episodes(self, task_id: str | Sequence[str] | None = None,
                 segments: Iterable[str] | None = None) -> pa.Table:
        """One row per episode: segment, task, episode, steps, return, cost, threshold,
        violated, policy, generation, encoder_hash, env, obs_dim, act_dim, chunk_offset,
        chunk_length, and ``row`` (position in the unfiltered table; ``load()['episode']``).
        ``segments``: only episodes of these segment files (None: all).
        """
        rows = self._select(self.catalog(), task_id)
        if segments is None:
            return rows
        return rows.filter(pc.is_in(rows.column("segment"),
                                    pa.array(sorted(segments), pa.string())))

    def _select(self, catalog: Catalog, task_id: str | Sequence[str] | None) -> pa.Table:
        table = catalog.table.append_column("row", pa.array(np.arange(catalog.table.num_rows)))
        if task_id is None:
            return table
        wanted = [task_id] if isinstance(task_id, str) else list(task_id)
        known = {t.id for t in catalog.tasks()}
        ids = []
        for text in wanted:
            try:
                canonical = TaskSpec.from_id(text).id
            except ValueError:
                canonical = text
            if canonical not in known:
                raise UnknownTaskError(f"unknown task id {text!r}; the store holds: "
                                       f"{', '.join(sorted(known)) or 'no tasks'}", self.path)
            ids.append(canonical)
        return table.filter(pc.is_in(table.column("task"), pa.array(ids)))

    # --- reading transitions ------------------------------------------------------------------

    def load(self, task_id: str | Sequence[str] | None = None,
             fields: Sequence[str] | None = None,
             segments: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """All transitions of the chosen tasks as numpy arrays, in episodes() row order.

        Args:
            task_id: one task id, several, or None for the whole store.
            fields: subset of obs, action, reward, next_obs, cost, threshold, terminated,
                truncated (default all).
            segments: only episodes of these segment files (names as in ``episodes()``),
                e.g. the ones added since a reader last looked; None for all.

        Returns:
            dict of float32 arrays (obs/next_obs [N, obs_dim], action [N, act_dim], others [N]),
            bool terminated/truncated, ``episode`` int64 (row of :meth:`episodes`) and ``t`` int32
            (step within the episode).
        """
        fields = _check_fields(fields)
        rows = self.episodes(task_id, segments)
        dims = _dims(rows, fields, self.path)
        steps = rows.column("steps").to_numpy().astype(np.int64)
        starts = np.concatenate([[0], np.cumsum(steps)])
        total = int(starts[-1])
        out: dict[str, np.ndarray] = {}
        for name in fields:
            shape = (total, dims[_MATRIX[name]]) if name in _MATRIX else (total,)
            out[name] = np.empty(shape, bool if name in BOOL_FIELDS else np.float32)
        out["episode"] = np.repeat(rows.column("row").to_numpy(), steps)
        out["t"] = (np.arange(total) - np.repeat(starts[:-1], steps)).astype(np.int32)
        for i, block in self._blocks(rows, fields):
            at = int(starts[i]) + block.t0
            for name in fields:
                out[name][at:at + block.steps] = getattr(block, name)
        return out

    def iter_episodes(self, task_id: str | Sequence[str] | None = None
                      ) -> Iterator[tuple[int, EpisodeData]]:
        """Yield (row of episodes(), EpisodeData) one whole episode at a time, in row order."""
        rows = self.episodes(task_id)
        pending: list[TransitionBlock] = []
        current = -1
        for i, block in self._blocks(rows, ARRAY_FIELDS):
            if i != current and pending:
                yield self._episode(rows, current, pending)
                pending = []
            current = i
            pending.append(block)
        if pending:
            yield self._episode(rows, current, pending)

    def _episode(self, rows: pa.Table, i: int, blocks: list[TransitionBlock]
                 ) -> tuple[int, EpisodeData]:
        row = rows.slice(i, 1).to_pylist()[0]
        arrays = {n: np.concatenate([getattr(b, n) for b in blocks]) for n in ARRAY_FIELDS}
        return row["row"], EpisodeData(task_id=row["task"], policy=row["policy"],
                                       generation=row["generation"], **arrays)

    def windows(self, k: int, task_id: str | Sequence[str] | None = None, stride: int | None = None,
                fields: Sequence[str] | None = None, shuffle: bool = False,
                seed: int | None = None) -> Iterator[dict[str, np.ndarray | str]]:
        """Context windows of ``k`` consecutive transitions of one episode, one task at a time.

        Args:
            k: window length in transitions.
            task_id: task(s) to draw from (default every task with episodes).
            stride: steps between window starts within an episode (default ``k``: disjoint).
            fields: as in :meth:`load`.
            shuffle: visit each task's windows in a random order.
            seed: seeds the shuffle.

        Yields:
            dicts of [k, ...] arrays (views into one task's loaded arrays) with the :meth:`load`
            keys, plus ``task`` (the task id).
        """
        rng = np.random.default_rng(seed)
        rows = self.episodes(task_id)
        for task in dict.fromkeys(rows.column("task").to_pylist()):
            data = self.load(task, fields)
            starts = window_starts(data["episode"], data["t"], k, stride or k)
            if shuffle:
                starts = rng.permutation(starts)
            for s in starts:
                window: dict[str, np.ndarray | str] = {n: a[s:s + k] for n, a in data.items()}
                window["task"] = task
                yield window

    def _blocks(self, rows: pa.Table, fields: Sequence[str]
                ) -> Iterator[tuple[int, TransitionBlock]]:
        """(position in ``rows``, block) for every TransitionBlock of the given episodes."""
        names = rows.column("segment").to_pylist()
        offsets = rows.column("chunk_offset").to_pylist()
        episode_ids = rows.column("episode").to_pylist()
        lengths = rows.column("steps").to_pylist()
        i = 0
        while i < len(names):
            path = self.segments_dir / names[i]
            with SegmentFile(path) as seg:
                by_offset = {c.chunk_start_offset: c for c in seg.summary.chunk_indexes}
                transitions = {c.id for c in seg.channels.values() if c.kind == "transitions"}
                end = i
                while end < len(names) and names[end] == path.name:
                    end += 1
                missing = [o for o in offsets[i:end] if o not in by_offset]
                if missing:
                    raise StoreError(f"catalog names a chunk at byte {missing[0]} that the "
                                     f"segment does not have", path)
                chunks = seg.read_chunks([by_offset[o] for o in offsets[i:end]])
                for j, messages in zip(range(i, end), chunks, strict=True):
                    covered = 0
                    for channel, _, data in messages:
                        if channel not in transitions:
                            continue
                        try:
                            block = TransitionBlock.decode(data, fields)
                        except StoreError as exc:
                            raise exc.at(path) from None
                        _check_block(block, episode_ids[j], lengths[j], covered, path)
                        covered += block.steps
                        yield j, block
                    if covered != lengths[j]:
                        raise RecordError(f"episode {episode_ids[j]} has {covered} steps in its "
                                          f"chunk, its summary says {lengths[j]}", path)
                i = end
                self.read_stats.chunks += seg.chunks_read
                self.read_stats.bytes += seg.bytes_read


def _check_block(block: TransitionBlock, episode_id: int, length: int, covered: int,
                 path: Path) -> None:
    if block.episode_id != episode_id or block.t0 != covered or covered + block.steps > length:
        raise RecordError(f"TransitionBlock of episode {block.episode_id} at t0={block.t0} "
                          f"({block.steps} steps) does not continue episode {episode_id} at "
                          f"t={covered} of {length}", path)


def _check_fields(fields: Sequence[str] | None) -> tuple[str, ...]:
    if fields is None:
        return ARRAY_FIELDS
    bad = [f for f in fields if f not in ARRAY_FIELDS]
    if bad:
        raise StoreError(f"unknown field(s) {bad}; expected some of {', '.join(ARRAY_FIELDS)}")
    return tuple(dict.fromkeys(fields))


def _dims(rows: pa.Table, fields: Sequence[str], path: Path) -> dict[str, int]:
    """The one obs/act size of the selected episodes (arrays cannot stack two)."""
    dims = {}
    for column in ("obs_dim", "act_dim"):
        values = set(rows.column(column).to_pylist())
        if len(values) > 1 and any(_MATRIX.get(f) == column for f in fields):
            raise StoreError(f"the selected tasks have {column} {sorted(values)}; load one env "
                             f"(or a list of tasks of one env) at a time", path)
        dims[column] = values.pop() if values else 0
    return dims

