"""Encoder finetuning inside the online loop: InfoNCE on the growing store, once per epoch.

Each epoch draws from every transition in the store (the offline segments and every segment the
loop has added so far), normalised with the checkpoint's statistics so z keeps its meaning, and
takes ``steps`` ``contrastive_step`` updates. The window sampler is built from the store once and
then only extended with the segments that appeared since (``Store.load(segments=...)``,
``WindowSampler.extend``), so an epoch's cost does not grow with the store. The finetuned encoder
is saved after each epoch; its sha256 tags the next epoch's segments, so every stored rollout
names an encoder file that exists.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch

from costar_data.encoder import SafeTaskEncoder, contrastive_step, save_checkpoint
from costar_data.encoder.data import load_tasks
from costar_data.encoder.windows import WindowSampler
from costar_data.store import Store


class EncoderFinetuner:
    """Owns the optimiser of an encoder being finetuned.

    Args:
        encoder: loaded with ``costar_data.encoder.load``.
        store: the store the loop appends to.
        steps: contrastive steps per epoch.
        lr: AdamW learning rate.
        groups: InfoNCE problems per step (each over all tasks in the store, two windows each).
        seed: seeds the window draws.
    """

    def __init__(self, encoder: SafeTaskEncoder, store: Store, steps: int, lr: float,
                 groups: int, seed: int) -> None:
        self.encoder, self.store = encoder, store
        self.steps, self.groups, self.seed = steps, groups, seed
        self.optimizer = torch.optim.AdamW(encoder.parameters(), lr=lr)
        self._sampler: WindowSampler | None = None
        self._seen: set[str] = set()  # segments whose episodes the sampler holds

    def _current_sampler(self) -> WindowSampler:
        """The sampler over every closed segment: built once, then extended with new ones."""
        segments = set(self.store.episodes().column("segment").to_pylist())
        new = segments - self._seen
        if self._sampler is None:
            tasks, arrays = load_tasks(self.store, segments=new)
            self._sampler = WindowSampler([t.id for t in tasks], arrays,
                                          self.encoder.config.window, 0.0, self.seed,
                                          self.encoder.normaliser,
                                          labels=self.encoder.labels or "task")
        elif new:
            tasks, arrays = load_tasks(self.store, min_tasks=0, segments=new)
            self._sampler.extend([t.id for t in tasks], arrays)
        self._seen = segments
        return self._sampler

    def epoch(self, epoch: int) -> dict[str, float]:
        """``steps`` InfoNCE updates on windows of the current store; returns mean scalars.

        Each problem holds every label that has a pair to draw (``pairable_labels``): a task
        the loop meets for the first time has one episode, and under constraint labels a
        positive comes from another episode, so its labels join from its second episode on.
        With fewer than two such labels there is no InfoNCE problem and the epoch takes no
        step (its scalars are NaN)."""
        sampler = self._current_sampler()
        sampler.generator.manual_seed(self.seed + epoch)
        ready = sampler.pairable_labels()
        steps = self.steps if len(ready) >= 2 else 0
        totals = {"loss": 0.0, "mi_bound": 0.0, "accuracy": 0.0}
        for _ in range(steps):
            stats = contrastive_step(self.encoder, self.optimizer,
                                     sampler.sample_pairs(self.groups, len(ready), among=ready))
            totals["loss"] += stats.loss
            totals["mi_bound"] += stats.mi_bound
            totals["accuracy"] += stats.accuracy
        self.encoder.eval()
        out = {f"encoder/{k}": v / steps if steps else math.nan for k, v in totals.items()}
        out["encoder/tasks"] = float(sampler.n_tasks)
        out["encoder/labels"] = float(len(ready))
        return out

    def save(self, path: Path) -> str:
        """Write the current encoder (the format ``encoder.load`` reads); returns its sha256."""
        meta = self.encoder.metadata
        digest = save_checkpoint(path, self.encoder, metrics=dict(meta.get("metrics") or {}),  # type: ignore[arg-type]
                                 store=dict(meta.get("store") or {}),  # type: ignore[arg-type]
                                 tasks=list(meta.get("tasks") or []))  # type: ignore[arg-type]
        self.encoder.hash = digest
        return digest

    def state_dict(self) -> dict[str, Any]:
        return {"encoder": self.encoder.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.encoder.load_state_dict(state["encoder"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.encoder.eval()
