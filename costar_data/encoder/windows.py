"""Context windows for contrastive training, sampled from per-task arrays held in memory.

Each task's transitions (``Store.load`` output: obs, action, …, plus ``episode`` and ``t``) are
turned into normalised tokens once and concatenated into one contiguous ``[T, F]`` tensor. A
window is then just the k rows ending at a sampled row: one vectorised gather per batch, no
per-window Python. Windows end anywhere in an episode, so they straddle the mid-episode cost
switch as often as the data does; a window ending before step k − 1 is left-padded and masked,
exactly as the online loop sees the start of an episode. Episodes, not steps, are split between
training and held-out windows, so held-out windows never overlap training ones.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from costar_data.encoder.errors import EncoderDataError
from costar_data.encoder.features import TOKEN_FIELDS, Normaliser, normalise, token_matrix

SPLITS = ("train", "heldout")
REQUIRED_FIELDS = (*TOKEN_FIELDS, "episode", "t")


@dataclass(frozen=True)
class WindowBatch:
    """Windows of normalised tokens, their masks and where each came from."""

    tokens: torch.Tensor  # [..., k, F] normalised tokens, zero where padded
    mask: torch.Tensor  # [..., k] bool, True for a real transition
    task: torch.Tensor  # [...] int64 index into WindowSampler.task_ids
    t_first: torch.Tensor  # [...] int64 episode step of the first real transition
    t_last: torch.Tensor  # [...] int64 episode step of the last transition


@dataclass(frozen=True)
class PairBatch:
    """``groups`` InfoNCE problems: anchor[g, i] and positive[g, i] share task i of group g."""

    anchor: WindowBatch  # fields [G, N, ...]
    positive: WindowBatch  # fields [G, N, ...]


@dataclass(frozen=True)
class _Pool:
    """Rows a window of one split may end at, grouped by task."""

    ends: torch.Tensor  # [R] int64 global row indices, task by task
    offset: torch.Tensor  # [n_tasks] int64 first position of each task in ``ends``
    count: torch.Tensor  # [n_tasks] int64 rows per task
    episodes: int  # episodes in this split, all tasks together


@dataclass(frozen=True)
class _Rows:
    """Per-row bookkeeping, in row order of the token tensor."""

    start: np.ndarray  # int64 row of the row's episode start (one distinct value per episode)
    t: np.ndarray  # int64 step within the episode
    task: np.ndarray  # int64 index into task_ids
    held: np.ndarray  # bool, row of a held-out episode


def _sorted_task(arrays: Mapping[str, np.ndarray], task_id: str) -> dict[str, np.ndarray]:
    missing = [name for name in REQUIRED_FIELDS if name not in arrays]
    if missing:
        raise EncoderDataError(f"task {task_id}: missing field(s) {', '.join(missing)}")
    episode = np.asarray(arrays["episode"], dtype=np.int64)
    t = np.asarray(arrays["t"], dtype=np.int64)
    if episode.ndim != 1 or episode.shape != t.shape or episode.size == 0:
        raise EncoderDataError(
            f"task {task_id}: expected non-empty 1-D 'episode' and 't' of one length, got "
            f"{episode.shape} and {t.shape}"
        )
    order = np.lexsort((t, episode))
    return {name: np.asarray(arrays[name])[order] for name in REQUIRED_FIELDS}


def _episode_starts(episode: np.ndarray, t: np.ndarray, task_id: str) -> np.ndarray:
    """Row index of each row's episode start; checks that an episode's steps are consecutive."""
    new = np.r_[True, episode[1:] != episode[:-1]]
    gaps = ~new & (np.diff(t, prepend=t[0]) != 1)
    if gaps.any():
        row = int(np.flatnonzero(gaps)[0])
        raise EncoderDataError(
            f"task {task_id}: episode {int(episode[row])} jumps from step {int(t[row - 1])} to "
            f"{int(t[row])}; windows need consecutive steps"
        )
    return np.maximum.accumulate(np.where(new, np.arange(len(episode)), 0))


def _heldout_episodes(
    episode: np.ndarray, fraction: float, seed: int, task_index: int, task_id: str
) -> np.ndarray:
    ids = np.unique(episode)
    if fraction == 0:
        return ids[:0]
    if len(ids) < 2:
        raise EncoderDataError(
            f"task {task_id}: {len(ids)} episode; at least 2 are needed to hold episodes out"
        )
    n_held = min(len(ids) - 1, max(1, round(fraction * len(ids))))
    return np.random.default_rng([seed, task_index]).permutation(ids)[:n_held]


class WindowSampler:
    """Samples windows of k consecutive transitions of one task, by split.

    Args:
        task_ids: one id per entry of ``arrays``.
        arrays: per task, fields shaped like ``Store.load`` output (obs ``[n, obs_dim]``,
            action, reward, next_obs, cost, threshold, episode, t).
        window: k, transitions per window.
        heldout_fraction: share of each task's episodes kept for evaluation; 0 keeps none
            (finetuning on everything).
        seed: seeds the episode split and the default generator of the draws.
        normaliser: token statistics to apply; fitted on the training rows when None (a
            finetuning run passes the checkpoint's, so z keeps its meaning).
        device: where the tokens live and windows are gathered.
    """

    def __init__(
        self,
        task_ids: Sequence[str],
        arrays: Sequence[Mapping[str, np.ndarray]],
        window: int,
        heldout_fraction: float = 0.25,
        seed: int = 0,
        normaliser: Normaliser | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        if len(task_ids) != len(arrays) or len(task_ids) < 1:
            raise EncoderDataError(f"windows: expected one array dict per task, got "
                                   f"{len(arrays)} for {len(task_ids)} tasks")
        if window < 1:
            raise EncoderDataError(f"windows: window = {window}, expected >= 1")
        self.task_ids = list(task_ids)
        self.window = window
        self.device = torch.device(device)
        self._heldout_fraction, self._seed = heldout_fraction, seed
        first = np.asarray(arrays[0].get("obs", np.zeros((0, 0))))
        action = np.asarray(arrays[0].get("action", np.zeros((0, 0))))
        if first.ndim != 2 or action.ndim != 2:
            raise EncoderDataError(f"task {task_ids[0]}: expected obs [n, obs_dim] and action "
                                   f"[n, act_dim], got {first.shape} and {action.shape}")
        self.obs_dim, self.act_dim = int(first.shape[1]), int(action.shape[1])

        tokens, rows = self._prepare(range(len(self.task_ids)), arrays, offset=0)
        self.normaliser = normaliser or Normaliser.fit(tokens[torch.from_numpy(~rows.held)])
        mean = torch.as_tensor(self.normaliser.mean)
        if mean.shape != (tokens.shape[1],):
            raise EncoderDataError(f"normaliser: statistics of {mean.shape[0]} features, the "
                                   f"data has {tokens.shape[1]}")
        self._rows = rows
        self._size = len(rows.t)
        self._buffer = self._normalise(tokens).contiguous().to(self.device)
        self._arange = torch.arange(window, device=self.device)
        self._index()
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def _prepare(self, task_indices: Iterable[int], arrays: Sequence[Mapping[str, np.ndarray]],
                 offset: int) -> tuple[torch.Tensor, _Rows]:
        """Raw tokens and row bookkeeping of some tasks' transitions, numbered from ``offset``."""
        tokens, starts, steps, tasks, held = [], [], [], [], []
        for index, raw in zip(task_indices, arrays, strict=True):
            task_id = self.task_ids[index]
            data = _sorted_task(raw, task_id)
            try:
                tokens.append(token_matrix(data, self.obs_dim, self.act_dim, f"task {task_id}"))
            except ValueError as error:
                raise EncoderDataError(str(error)) from None
            starts.append(_episode_starts(data["episode"], data["t"], task_id) + offset)
            steps.append(data["t"])
            tasks.append(np.full(len(data["t"]), index, dtype=np.int64))
            out = _heldout_episodes(data["episode"], self._heldout_fraction, self._seed, index,
                                    task_id)
            held.append(np.isin(data["episode"], out))
            offset += len(data["t"])
        return torch.cat(tokens), _Rows(np.concatenate(starts), np.concatenate(steps),
                                        np.concatenate(tasks), np.concatenate(held))

    def _normalise(self, tokens: torch.Tensor) -> torch.Tensor:
        return normalise(tokens, torch.as_tensor(self.normaliser.mean),
                         torch.as_tensor(self.normaliser.std))

    def _index(self) -> None:
        """Device copies of the row bookkeeping and the per-split pools, after rows changed."""
        rows = self._rows
        self._tokens = self._buffer[:self._size]
        self._start = torch.from_numpy(rows.start).to(self.device)
        self._t = torch.from_numpy(rows.t).to(self.device)
        self._row_task = torch.from_numpy(rows.task).to(self.device)
        self._pools = {
            split: self._pool(mask, rows.task, rows.start)
            for split, mask in (("train", ~rows.held), ("heldout", rows.held))
        }

    def extend(self, task_ids: Sequence[str], arrays: Sequence[Mapping[str, np.ndarray]]) -> None:
        """Add transitions of further episodes (of known tasks or new ones), normalised with the
        sampler's statistics and split with its held-out fraction. The online loop's encoder
        finetuning adds each epoch's new segments this way instead of reloading the store."""
        indices = []
        for task_id in task_ids:
            if task_id not in self.task_ids:
                self.task_ids.append(task_id)
            indices.append(self.task_ids.index(task_id))
        if not indices:
            return
        tokens, rows = self._prepare(indices, arrays, offset=self._size)
        new = self._normalise(tokens).to(self.device)
        end = self._size + new.shape[0]
        if end > self._buffer.shape[0]:  # grow by doubling: amortised O(1) per added row
            grown = self._buffer.new_empty((max(end, 2 * self._buffer.shape[0]), new.shape[1]))
            grown[:self._size] = self._buffer[:self._size]
            self._buffer = grown
        self._buffer[self._size:end] = new
        self._size = end
        self._rows = _Rows(**{f.name: np.concatenate([getattr(self._rows, f.name),
                                                      getattr(rows, f.name)])
                              for f in fields(_Rows)})
        self._index()

    def _pool(self, rows: np.ndarray, row_task: np.ndarray, episode_key: np.ndarray) -> _Pool:
        ends = np.flatnonzero(rows)
        # grouped by task (rows are task-major per added batch, so this sort merges few runs)
        ends = ends[np.argsort(row_task[ends], kind="stable")]
        count = np.bincount(row_task[ends], minlength=len(self.task_ids))
        offset = np.concatenate([[0], np.cumsum(count)[:-1]])
        return _Pool(
            ends=torch.from_numpy(ends).to(self.device),
            offset=torch.from_numpy(offset).to(self.device),
            count=torch.from_numpy(count).to(self.device),
            episodes=len(np.unique(episode_key[ends])),
        )

    @property
    def n_tasks(self) -> int:
        return len(self.task_ids)

    def steps(self, split: str) -> int:
        """Transitions in ``split`` ('train' or 'heldout')."""
        return int(self._pool_of(split).ends.numel())

    def episodes(self, split: str) -> int:
        """Episodes in ``split``."""
        return self._pool_of(split).episodes

    def _pool_of(self, split: str) -> _Pool:
        if split not in self._pools:
            raise ValueError(f"split {split!r}: expected one of {', '.join(SPLITS)}")
        return self._pools[split]

    def _draw_ends(
        self, split: str, task: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        pool = self._pool_of(split)
        count = pool.count[task]
        if bool((count == 0).any()):
            empty = self.task_ids[int(task[count == 0][0])]
            raise EncoderDataError(f"task {empty}: no {split} transitions to draw windows from")
        u = torch.rand(task.shape, generator=generator, device=self.device)
        position = torch.minimum((u * count).long(), count - 1)
        return pool.ends[pool.offset[task] + position]

    def _gather(self, ends: torch.Tensor) -> WindowBatch:
        rows = ends.unsqueeze(-1) - (self.window - 1) + self._arange
        start = self._start[ends]
        mask = rows >= start.unsqueeze(-1)
        tokens = self._tokens[rows.clamp(min=0)] * mask.unsqueeze(-1)
        first = torch.maximum(rows[..., 0], start)
        return WindowBatch(tokens, mask, self._row_task[ends], self._t[first], self._t[ends])

    def sample_pairs(
        self, groups: int, n_tasks: int, generator: torch.Generator | None = None,
        split: str = "train",
    ) -> PairBatch:
        """``groups`` InfoNCE problems, each over ``n_tasks`` distinct tasks × 2 windows."""
        if not 2 <= n_tasks <= self.n_tasks:
            raise EncoderDataError(
                f"batch_tasks = {n_tasks}: expected 2..{self.n_tasks} (tasks in the data)"
            )
        gen = generator or self.generator
        scores = torch.rand(groups, self.n_tasks, generator=gen, device=self.device)
        task = scores.argsort(dim=-1)[:, :n_tasks]
        return PairBatch(self._gather(self._draw_ends(split, task, gen)),
                         self._gather(self._draw_ends(split, task, gen)))

    def sample_windows(
        self, split: str, per_task: int, generator: torch.Generator | None = None
    ) -> WindowBatch:
        """``per_task`` windows of every task, task-major: fields ``[n_tasks * per_task, ...]``."""
        task = torch.arange(self.n_tasks, device=self.device).repeat_interleave(per_task)
        return self._gather(self._draw_ends(split, task, generator or self.generator))
