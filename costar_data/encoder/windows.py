"""Context windows for contrastive training, sampled from per-task arrays held in memory.

Each task's transitions (``Store.load`` output: obs, action, …, plus ``episode`` and ``t``) are
turned into derived, normalised tokens once (the encoder's ``TokenLayout``, so training sees the
features ``encode`` derives) and concatenated into one contiguous ``[T, F]`` tensor. A window is
then just the k rows ending at a sampled row: one vectorised gather per batch, no per-window
Python. A window ending before step k − 1 is left-padded and masked, exactly as the online loop
sees the start of an episode. Episodes, not steps, are split between training and held-out
windows, so held-out windows never overlap training ones.

Contrastive labels (``labels``):

* ``constraint``: a window's label is the constraint active over it,
  ``TaskSpec.constraint_at(t)`` — env, layout or velocity limit, and τ — so ``A`` and ``A>B@500``
  before step 500 share a label instead of being each other's negatives. Windows that straddle a
  switch have no label and are never drawn for pairs; the positive of an anchor comes from a
  *different episode* of its label, so an encoder cannot pass by fingerprinting an episode.
* ``recent`` (``costar-pretrain-encoder``'s default since 2026-12-21): as ``constraint``, but
  over the window's last k / 4 steps only (``recent_steps``): a window that crossed a switch at
  least k / 4 steps ago is drawn, labelled by the new constraint, so the encoder learns to read
  the newest transitions. With the recency pooling of ``EncoderConfig.pool_halflife`` the online
  z follows a switch in ~15 steps instead of 20-40; with the plain mean this label alone did not
  (benchmarks/results/conditioning-pool.md).
* ``recent-cost``: as ``recent``, with τ left out of the label: the cost function alone (layout
  or velocity limit), for an encoder whose tokens do not show τ (``invariant-notau``), so tasks
  that differ only by τ are one label instead of negatives no z could separate.
* ``task``: the COSTAR paper's: the label is the task id, any window (also across the switch),
  the positive from any episode of the task.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from costar_data.encoder.config import DEFAULT_TOKENS, LABELS
from costar_data.encoder.errors import EncoderDataError
from costar_data.encoder.features import TOKEN_FIELDS, Normaliser, normalise, token_matrix
from costar_data.encoder.tokens import TokenLayout
from costar_data.tasks import TaskSpec

SPLITS = ("train", "heldout")
REQUIRED_FIELDS = (*TOKEN_FIELDS, "episode", "t")


def recent_steps(window: int) -> int:
    """Steps at a window's end whose constraint a ``recent`` label is: k / 4 (16 of 64)."""
    return max(1, window // 4)


@dataclass(frozen=True)
class WindowBatch:
    """Windows of normalised tokens, their masks and where each came from."""

    tokens: torch.Tensor  # [..., k, F] normalised tokens, zero where padded
    mask: torch.Tensor  # [..., k] bool, True for a real transition
    task: torch.Tensor  # [...] int64 index into WindowSampler.task_ids
    label: torch.Tensor  # [...] int64 index into WindowSampler.label_ids (-1: straddles a switch)
    episode: torch.Tensor  # [...] int64 key of the window's episode (row of its first step)
    t_first: torch.Tensor  # [...] int64 episode step of the first real transition
    t_last: torch.Tensor  # [...] int64 episode step of the last transition


@dataclass(frozen=True)
class PairBatch:
    """``groups`` InfoNCE problems: anchor[g, i] and positive[g, i] share label i of group g."""

    anchor: WindowBatch  # fields [G, N, ...]
    positive: WindowBatch  # fields [G, N, ...]


@dataclass(frozen=True)
class _Pool:
    """Rows a window of one split may end at, grouped by key (task or label), then by episode."""

    ends: torch.Tensor  # [R] int64 global row indices, key by key, episode by episode
    offset: torch.Tensor  # [n_keys] int64 first position of each key in ``ends``
    count: torch.Tensor  # [n_keys] int64 rows per key
    run_first: torch.Tensor  # [R] int64 position in ``ends`` of the first row of its episode
    run_length: torch.Tensor  # [R] int64 rows of its episode under the same key
    key_episodes: torch.Tensor  # [n_keys] int64 episodes per key
    episodes: int  # episodes in this split, all keys together


@dataclass(frozen=True)
class _Rows:
    """Per-row bookkeeping, in row order of the token tensor."""

    start: np.ndarray  # int64 row of the row's episode start (one distinct value per episode)
    t: np.ndarray  # int64 step within the episode
    task: np.ndarray  # int64 index into task_ids
    label: np.ndarray  # int64 index into label_ids, -1 where the window ending here straddles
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
            finetuning run passes the checkpoint's, so z keeps its meaning, and its token
            layout).
        device: where the tokens live and windows are gathered.
        tokens: token layout kind (``tokens.py``); None takes the normaliser's, else
            ``invariant``.
        labels: ``recent``, ``recent-cost``, ``constraint`` or ``task`` (module docstring).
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
        tokens: str | None = None,
        labels: str = "recent",
    ) -> None:
        if len(task_ids) != len(arrays) or len(task_ids) < 1:
            raise EncoderDataError(f"windows: expected one array dict per task, got "
                                   f"{len(arrays)} for {len(task_ids)} tasks")
        if window < 1:
            raise EncoderDataError(f"windows: window = {window}, expected >= 1")
        if labels not in LABELS:
            raise EncoderDataError(f"labels = {labels!r}: expected one of {', '.join(LABELS)}")
        bound = normaliser.tokens if normaliser is not None else None
        if tokens is not None and bound is not None and tokens != bound:
            raise EncoderDataError(f"tokens = {tokens!r}, but the normaliser holds statistics "
                                   f"of {bound!r} tokens")
        self.task_ids = list(task_ids)
        self.specs = [TaskSpec.from_id(task_id) for task_id in self.task_ids]
        self.labels = labels
        self.label_ids: list[str] = []  # what WindowBatch.label indexes
        self.window = window
        self.device = torch.device(device)
        self._heldout_fraction, self._seed = heldout_fraction, seed
        first = np.asarray(arrays[0].get("obs", np.zeros((0, 0))))
        action = np.asarray(arrays[0].get("action", np.zeros((0, 0))))
        if first.ndim != 2 or action.ndim != 2:
            raise EncoderDataError(f"task {task_ids[0]}: expected obs [n, obs_dim] and action "
                                   f"[n, act_dim], got {first.shape} and {action.shape}")
        self.obs_dim, self.act_dim = int(first.shape[1]), int(action.shape[1])
        envs = sorted({spec.env for spec in self.specs})
        if len(envs) > 1:
            raise EncoderDataError(f"windows: tasks of several envs ({', '.join(envs)}); an "
                                   f"encoder is per env")
        try:
            self.layout = TokenLayout.build(tokens or bound or DEFAULT_TOKENS, envs[0],
                                            self.obs_dim, self.act_dim)
        except ValueError as error:
            raise EncoderDataError(str(error)) from None

        tokens_, rows = self._prepare(range(len(self.task_ids)), arrays, offset=0)
        self.normaliser = normaliser or Normaliser.fit(tokens_[torch.from_numpy(~rows.held)],
                                                       self.layout.kind)
        mean = torch.as_tensor(self.normaliser.mean)
        if mean.shape != (tokens_.shape[1],):
            raise EncoderDataError(f"normaliser: statistics of {mean.shape[0]} features, the "
                                   f"data has {tokens_.shape[1]}")
        self._rows = rows
        self._size = len(rows.t)
        self._buffer = self._normalise(tokens_).contiguous().to(self.device)
        self._arange = torch.arange(window, device=self.device)
        self._index()
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def _label_index(self, label_id: str) -> int:
        if label_id not in self.label_ids:
            self.label_ids.append(label_id)
        return self.label_ids.index(label_id)

    def _row_labels(self, index: int, t: np.ndarray) -> np.ndarray:
        """Label of the window ending at each row (by its step ``t``), -1 where it straddles."""
        if self.labels == "task":
            return np.full(len(t), self._label_index(self.task_ids[index]), np.int64)
        spec = self.specs[index]
        horizon = int(t.max(initial=0)) + 1
        per_step = np.array([self._label_index(self._constraint_label(spec, step))
                             for step in range(horizon)], dtype=np.int64)
        span = recent_steps(self.window) if self.labels.startswith("recent") else self.window
        first = np.maximum(t - (span - 1), 0)
        return np.where(per_step[first] == per_step[t], per_step[t], -1)

    def _constraint_label(self, spec: TaskSpec, step: int) -> str:
        """The constraint active at ``step``: its id, or env and cost function (``recent-cost``)."""
        active = spec.constraint_at(step)
        return f"{active.env}:{active.schedule}" if self.labels == "recent-cost" else active.id

    def _prepare(self, task_indices: Iterable[int], arrays: Sequence[Mapping[str, np.ndarray]],
                 offset: int) -> tuple[torch.Tensor, _Rows]:
        """Derived tokens and row bookkeeping of some tasks' transitions, numbered from
        ``offset``."""
        tokens, starts, steps, tasks, labels, held = [], [], [], [], [], []
        for index, raw in zip(task_indices, arrays, strict=True):
            task_id = self.task_ids[index]
            data = _sorted_task(raw, task_id)
            try:
                matrix = token_matrix(data, self.obs_dim, self.act_dim, f"task {task_id}")
            except ValueError as error:
                raise EncoderDataError(str(error)) from None
            tokens.append(self.layout.derive(matrix))
            starts.append(_episode_starts(data["episode"], data["t"], task_id) + offset)
            steps.append(data["t"])
            tasks.append(np.full(len(data["t"]), index, dtype=np.int64))
            labels.append(self._row_labels(index, data["t"]))
            out = _heldout_episodes(data["episode"], self._heldout_fraction, self._seed, index,
                                    task_id)
            held.append(np.isin(data["episode"], out))
            offset += len(data["t"])
        return torch.cat(tokens), _Rows(np.concatenate(starts), np.concatenate(steps),
                                        np.concatenate(tasks), np.concatenate(labels),
                                        np.concatenate(held))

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
        self._row_label = torch.from_numpy(rows.label).to(self.device)
        self._pools = {  # by task, every row: task-major windows for evaluation
            split: self._pool(mask, rows.task, len(self.task_ids), rows.start)
            for split, mask in (("train", ~rows.held), ("heldout", rows.held))
        }
        self._label_pools = {  # by label, rows whose window has one: what pairs are drawn from
            split: self._pool(mask & (rows.label >= 0), rows.label, len(self.label_ids),
                              rows.start)
            for split, mask in (("train", ~rows.held), ("heldout", rows.held))
        }

    def extend(self, task_ids: Sequence[str], arrays: Sequence[Mapping[str, np.ndarray]]) -> None:
        """Add transitions of further episodes (of known tasks or new ones), normalised with the
        sampler's statistics and split with its held-out fraction. The online loop's encoder
        finetuning adds each epoch's new segments this way instead of reloading the store."""
        indices = []
        for task_id in task_ids:
            if task_id not in self.task_ids:
                spec = TaskSpec.from_id(task_id)
                if spec.env != self.specs[0].env:
                    raise EncoderDataError(f"task {task_id}: the sampler holds "
                                           f"{self.specs[0].env} tasks; an encoder is per env")
                self.task_ids.append(task_id)
                self.specs.append(spec)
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

    def _pool(self, rows: np.ndarray, row_key: np.ndarray, n_keys: int,
              episode_key: np.ndarray) -> _Pool:
        ends = np.flatnonzero(rows)
        # grouped by key, then by episode (rows of one episode are consecutive, so a stable
        # sort by (key, episode start) keeps each episode's rows in step order)
        ends = ends[np.lexsort((episode_key[ends], row_key[ends]))]
        key, episode = row_key[ends], episode_key[ends]
        count = np.bincount(key, minlength=n_keys)
        offset = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
        new_run = np.r_[True, (key[1:] != key[:-1]) | (episode[1:] != episode[:-1])][:len(ends)]
        run_first = np.maximum.accumulate(np.where(new_run, np.arange(len(ends)), 0))
        run_id = np.cumsum(new_run) - 1
        run_length = np.bincount(run_id)[run_id] if len(ends) else run_id
        key_episodes = np.bincount(key[new_run], minlength=n_keys)
        return _Pool(
            ends=torch.from_numpy(ends).to(self.device),
            offset=torch.from_numpy(offset).to(self.device),
            count=torch.from_numpy(count).to(self.device),
            run_first=torch.from_numpy(run_first.astype(np.int64)).to(self.device),
            run_length=torch.from_numpy(run_length.astype(np.int64)).to(self.device),
            key_episodes=torch.from_numpy(key_episodes.astype(np.int64)).to(self.device),
            episodes=len(np.unique(episode)),
        )

    @property
    def n_tasks(self) -> int:
        return len(self.task_ids)

    @property
    def n_labels(self) -> int:
        """Distinct contrastive labels (tasks, or constraints): the most an InfoNCE problem
        can hold."""
        return len(self.label_ids)

    def steps(self, split: str) -> int:
        """Transitions in ``split`` ('train' or 'heldout')."""
        return int(self._pool_of(split).ends.numel())

    def episodes(self, split: str) -> int:
        """Episodes in ``split``."""
        return self._pool_of(split).episodes

    def _pool_of(self, split: str, by_label: bool = False) -> _Pool:
        if split not in self._pools:
            raise ValueError(f"split {split!r}: expected one of {', '.join(SPLITS)}")
        return (self._label_pools if by_label else self._pools)[split]

    def _draw_positions(self, pool: _Pool, key: torch.Tensor, generator: torch.Generator,
                        names: Sequence[str], split: str) -> torch.Tensor:
        count = pool.count[key]
        if bool((count == 0).any()):
            empty = names[int(key[count == 0][0])]
            raise EncoderDataError(f"{empty}: no {split} transitions to draw windows from")
        u = torch.rand(key.shape, generator=generator, device=self.device)
        return pool.offset[key] + torch.minimum((u * count).long(), count - 1)

    def _draw_ends(
        self, split: str, task: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        pool = self._pool_of(split)
        return pool.ends[self._draw_positions(pool, task, generator,
                                              [f"task {t}" for t in self.task_ids], split)]

    def _gather(self, ends: torch.Tensor) -> WindowBatch:
        rows = ends.unsqueeze(-1) - (self.window - 1) + self._arange
        start = self._start[ends]
        mask = rows >= start.unsqueeze(-1)
        tokens = self._tokens[rows.clamp(min=0)] * mask.unsqueeze(-1)
        first = torch.maximum(rows[..., 0], start)
        return WindowBatch(tokens, mask, self._row_task[ends], self._row_label[ends], start,
                           self._t[first], self._t[ends])

    def label_episodes(self, split: str) -> np.ndarray:
        """``[n_labels]`` episodes of ``split`` that hold windows of each label."""
        return self._pool_of(split, by_label=True).key_episodes.cpu().numpy()

    def _distinct(self, distinct_episodes: bool | None) -> bool:
        """Whether positives come from another episode than their anchor (default: unless
        ``labels="task"``)."""
        return self.labels != "task" if distinct_episodes is None else distinct_episodes

    def pairable_labels(self, split: str = "train",
                        distinct_episodes: bool | None = None) -> torch.Tensor:
        """Indices of the labels ``sample_pairs`` can draw an (anchor, positive) pair of: with
        windows in two episodes of ``split`` (in one, where a positive may share its anchor's
        episode). A task's first episode in a growing store is not one yet."""
        need = 2 if self._distinct(distinct_episodes) else 1
        return torch.nonzero(self._pool_of(split, by_label=True).key_episodes >= need).flatten()

    def sample_pairs(
        self, groups: int, n_tasks: int, generator: torch.Generator | None = None,
        split: str = "train", distinct_episodes: bool | None = None,
        among: torch.Tensor | None = None,
    ) -> PairBatch:
        """``groups`` InfoNCE problems, each over ``n_tasks`` distinct labels × 2 windows.

        ``distinct_episodes`` (default: True unless ``labels="task"``) draws the positive
        from another episode than its anchor (uniformly from the label's rows outside the
        anchor's episode). ``among`` (label indices, default: all) limits the labels drawn;
        with all of them in order it draws exactly what the default does.
        """
        among = torch.arange(self.n_labels, device=self.device) if among is None else among
        if not 2 <= n_tasks <= len(among):
            raise EncoderDataError(
                f"batch_tasks = {n_tasks}: expected 2..{len(among)} (labels in the data)"
            )
        gen = generator or self.generator
        pool = self._pool_of(split, by_label=True)
        names = [f"label {label}" for label in self.label_ids]
        scores = torch.rand(groups, len(among), generator=gen, device=self.device)
        label = among.to(self.device)[scores.argsort(dim=-1)[:, :n_tasks]]
        anchor = self._draw_positions(pool, label, gen, names, split)
        if not self._distinct(distinct_episodes):
            positive = self._draw_positions(pool, label, gen, names, split)
        else:
            single = pool.key_episodes[label] < 2
            if bool(single.any()):
                lonely = self.label_ids[int(label[single][0])]
                raise EncoderDataError(f"label {lonely}: {split} windows of one episode only; "
                                       f"positives come from two episodes (collect more)")
            first, length = pool.run_first[anchor], pool.run_length[anchor]
            others = pool.count[label] - length
            u = torch.rand(label.shape, generator=gen, device=self.device)
            skip = pool.offset[label] + torch.minimum((u * others).long(), others - 1)
            positive = torch.where(skip >= first, skip + length, skip)
        return PairBatch(self._gather(pool.ends[anchor]), self._gather(pool.ends[positive]))

    def sample_windows(
        self, split: str, per_task: int, generator: torch.Generator | None = None
    ) -> WindowBatch:
        """``per_task`` windows of every task, task-major: fields ``[n_tasks * per_task, ...]``."""
        task = torch.arange(self.n_tasks, device=self.device).repeat_interleave(per_task)
        return self._gather(self._draw_ends(split, task, generator or self.generator))

    def sample_label_windows(
        self, split: str, per_label: int, generator: torch.Generator | None = None
    ) -> WindowBatch:
        """``per_label`` windows of every label (only windows that have one), label-major."""
        pool = self._pool_of(split, by_label=True)
        label = torch.arange(self.n_labels, device=self.device).repeat_interleave(per_label)
        names = [f"label {label}" for label in self.label_ids]
        positions = self._draw_positions(pool, label, generator or self.generator, names, split)
        return self._gather(pool.ends[positions])
