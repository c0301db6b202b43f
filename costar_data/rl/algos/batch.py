"""The flat training batch every algorithm consumes, and its minibatch iterator."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields

import torch


@dataclass
class Batch:
    """One epoch's transitions, flattened over (step, env).

    ``x`` is already normalised with the statistics the rollout acted with, so
    ``actor(x).log_prob(action)`` reproduces ``logp`` before any update.
    """

    x: torch.Tensor  # [B, obs_dim + context_dim] network input concat(s, context), normalised
    action: torch.Tensor  # [B, act_dim] sampled action (before clipping to the action space)
    logp: torch.Tensor  # [B] log π_old(a|s) at collection time
    adv_r: torch.Tensor  # [B] reward advantage (standardised if configured)
    adv_c: torch.Tensor  # [B] cost advantage (centred if configured, never rescaled)
    target_r: torch.Tensor  # [B] reward-critic regression target (λ-return)
    target_c: torch.Tensor  # [B] cost-critic regression target (λ-return)
    task: torch.Tensor  # [B] int64 index of the sample's task in the suite (its constraint)

    def __post_init__(self) -> None:
        n = self.x.shape[0]
        for f in fields(self):
            value = getattr(self, f.name)
            if value.shape[0] != n:
                raise ValueError(f"Batch.{f.name}: {value.shape[0]} rows, expected {n} (as x)")

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def per_sample(self, per_task: torch.Tensor) -> torch.Tensor:
        """A per-task tensor ``[n_tasks, ...]`` read out for every sample's task."""
        if len(self) and (int(self.task.min()) < 0 or int(self.task.max()) >= len(per_task)):
            raise ValueError(f"Batch.task: indices {int(self.task.min())}..{int(self.task.max())}"
                             f", expected 0..{len(per_task) - 1} (tasks of the suite)")
        return per_task[self.task]

    def index(self, idx: torch.Tensor) -> Batch:
        """The rows ``idx`` of every field."""
        return Batch(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def view(self, start: int, stop: int) -> Batch:
        """Rows ``start:stop`` of every field, as views (no copy)."""
        return Batch(**{f.name: getattr(self, f.name)[start:stop] for f in fields(self)})

    def shuffled(self, generator: torch.Generator,
                 *extra: torch.Tensor) -> tuple[Batch, list[torch.Tensor]]:
        """The batch (and per-row ``extra`` tensors) in one random order: one gather per field
        per pass, so the minibatches of the pass are cheap contiguous views."""
        perm = torch.randperm(len(self), generator=generator)
        return self.index(perm), [t[perm] for t in extra]

    def spans(self, batch_size: int) -> Iterator[tuple[int, int]]:
        """``(start, stop)`` of consecutive minibatches of ``batch_size`` (last may be short)."""
        for start in range(0, len(self), batch_size):
            yield start, min(start + batch_size, len(self))

    def minibatches(self, batch_size: int, generator: torch.Generator) -> Iterator[Batch]:
        """One shuffled pass in minibatches of ``batch_size``."""
        shuffled, _ = self.shuffled(generator)
        for start, stop in self.spans(batch_size):
            yield shuffled.view(start, stop)


def standardize(x: torch.Tensor) -> torch.Tensor:
    """Zero mean, unit std (OmniSafe's standardized_rew_adv); a constant vector maps to zeros."""
    return (x - x.mean()) / (x.std(unbiased=False) + 1e-8)


def center(x: torch.Tensor) -> torch.Tensor:
    """Zero mean, scale kept (OmniSafe's standardized_cost_adv: "AdvC is only centered")."""
    return x - x.mean()
