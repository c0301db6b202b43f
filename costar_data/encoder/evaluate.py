"""Held-out evaluation: task identification by nearest prototype, and the held-out InfoNCE bound.

Accuracy: every task's prototype is the mean of the unit-normalised z of ``prototype_windows``
*training* windows; a held-out window is assigned the task whose prototype is most
cosine-similar. Chance is 1 / n_tasks. This answers the question the RL policy faces (which of
the known tasks is this?) and, unlike in-batch retrieval, does not depend on the batch size.

Held-out bound: the held-out windows of each task are paired up (0 with 1, 2 with 3, …) into
InfoNCE problems over all n_tasks tasks, so its log N is log n_tasks.

With constraint labels (``WindowSampler(labels="constraint")``) the same two numbers are also
computed over labels: prototypes of each label's training windows, held-out windows that lie
wholly inside one constraint, and held-out pairs drawn as training pairs are (positives from
different episodes, unless some label has a single held-out episode, as in a tiny store);
``label_*`` fields, NaN under task labels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional

from costar_data.encoder.ambiguity import compatible_tasks
from costar_data.encoder.infonce import info_nce
from costar_data.encoder.model import SafeTaskEncoder
from costar_data.encoder.windows import PairBatch, WindowBatch, WindowSampler
from costar_data.tasks import TaskSpec

# Windows encoded per forward pass during evaluation (bounds memory, not results).
EVAL_CHUNK = 512


@dataclass(frozen=True)
class EvalSet:
    """Fixed windows evaluated at every evaluation, so curves show the model, not the draw."""

    prototypes: WindowBatch  # [n_tasks * P] training windows, task-major
    queries: WindowBatch  # [n_tasks * M] held-out windows, task-major
    compatible: np.ndarray  # [n_tasks * M, n_tasks] bool: tasks a query coincides with
    n_tasks: int
    label_prototypes: WindowBatch | None = None  # [n_labels * P] training windows, label-major
    label_queries: WindowBatch | None = None  # [n_labels * M] held-out windows, label-major
    label_pairs: PairBatch | None = None  # [M / 2, n_labels] held-out pairs
    n_labels: int = 0

    @classmethod
    def draw(
        cls, sampler: WindowSampler, tasks: list[TaskSpec], prototypes: int, queries: int,
        seed: int,
    ) -> EvalSet:
        generator = torch.Generator(device=sampler.device).manual_seed(seed + 1_000_003)
        proto = sampler.sample_windows("train", prototypes, generator)
        query = sampler.sample_windows("heldout", queries, generator)
        compatible = compatible_tasks(
            tasks, query.task.cpu().numpy(), query.t_first.cpu().numpy(),
            query.t_last.cpu().numpy(),
        )
        if sampler.labels == "task":
            return cls(proto, query, compatible, sampler.n_tasks)
        return cls(proto, query, compatible, sampler.n_tasks,
                   sampler.sample_label_windows("train", prototypes, generator),
                   sampler.sample_label_windows("heldout", queries, generator),
                   sampler.sample_pairs(queries // 2, sampler.n_labels, generator, "heldout",
                                        bool((sampler.label_episodes("heldout") >= 2).all())),
                   sampler.n_labels)


@dataclass(frozen=True)
class EvalResult:
    """Held-out metrics of one evaluation."""

    accuracy: float  # prototype task identification, all held-out windows
    chance: float  # 1 / n_tasks
    loss: float  # held-out InfoNCE over all tasks
    mi_bound: float  # log n_tasks − loss
    log_n: float  # log n_tasks
    windows: int  # held-out windows evaluated
    ambiguous: int  # windows that coincide with another task over their span
    accuracy_unambiguous: float  # accuracy on the rest (NaN when none)
    accuracy_compatible: float  # share predicted as any task the window coincides with
    z: np.ndarray  # [windows, z_dim] held-out z, for plots
    task: np.ndarray  # [windows] true task index
    predicted: np.ndarray  # [windows] predicted task index
    label_accuracy: float = math.nan  # nearest label prototype, held-out single-label windows
    label_mi_bound: float = math.nan  # log n_labels − held-out InfoNCE over labels
    label_log_n: float = math.nan  # log n_labels


def confusions(result: EvalResult, task_ids: list[str], top: int = 5) -> list[dict[str, object]]:
    """The most frequent (true task, predicted task) errors among the held-out windows, as
    ``{"true", "predicted", "windows"}`` rows, most frequent first: which tasks z mixes up."""
    wrong = result.predicted != result.task
    pairs, counts = np.unique(np.stack([result.task[wrong], result.predicted[wrong]], axis=1),
                              axis=0, return_counts=True)
    order = np.argsort(-counts, kind="stable")[:top]
    return [{"true": task_ids[int(pairs[i, 0])], "predicted": task_ids[int(pairs[i, 1])],
             "windows": int(counts[i])} for i in order]


def encode_batch(model: SafeTaskEncoder, windows: WindowBatch) -> torch.Tensor:
    """z of normalised windows ``[W, k, F]`` in chunks, without gradients."""
    with torch.no_grad():
        return torch.cat([
            model(windows.tokens[i:i + EVAL_CHUNK], windows.mask[i:i + EVAL_CHUNK])
            for i in range(0, windows.tokens.shape[0], EVAL_CHUNK)
        ])


def _nearest_prototype(model: SafeTaskEncoder, prototypes: WindowBatch, queries: WindowBatch,
                       n: int) -> tuple[torch.Tensor, np.ndarray]:
    """z of the queries and the index of their most cosine-similar class prototype."""
    proto_z = functional.normalize(encode_batch(model, prototypes), dim=-1)
    centres = functional.normalize(proto_z.reshape(n, -1, proto_z.shape[-1]).mean(1), dim=-1)
    z = encode_batch(model, queries)
    return z, (functional.normalize(z, dim=-1) @ centres.T).argmax(dim=-1).cpu().numpy()


def _label_metrics(model: SafeTaskEncoder, eval_set: EvalSet) -> dict[str, float]:
    if eval_set.label_prototypes is None or eval_set.label_queries is None:
        return {}
    assert eval_set.label_pairs is not None
    n = eval_set.n_labels
    _, predicted = _nearest_prototype(model, eval_set.label_prototypes, eval_set.label_queries, n)
    truth = eval_set.label_queries.label.cpu().numpy()
    pairs = eval_set.label_pairs
    with torch.no_grad():
        held = info_nce(model(pairs.anchor.tokens, pairs.anchor.mask),
                        model(pairs.positive.tokens, pairs.positive.mask), model.config.temperature)
    return {"label_accuracy": float((predicted == truth).mean()),
            "label_mi_bound": held.mi_bound, "label_log_n": math.log(n)}


def evaluate(model: SafeTaskEncoder, eval_set: EvalSet) -> EvalResult:
    """Held-out metrics of ``model`` (left in eval mode; the caller restores train mode)."""
    model.eval()
    n = eval_set.n_tasks
    z, predicted = _nearest_prototype(model, eval_set.prototypes, eval_set.queries, n)
    task = eval_set.queries.task.cpu().numpy()
    correct = predicted == task
    ambiguous = eval_set.compatible.sum(axis=1) > 1
    per_task = z.reshape(n, -1, z.shape[-1])
    held = info_nce(per_task[:, 0::2].transpose(0, 1), per_task[:, 1::2].transpose(0, 1),
                    model.config.temperature)
    return EvalResult(
        accuracy=float(correct.mean()),
        chance=1.0 / n,
        loss=float(held.loss),
        mi_bound=held.mi_bound,
        log_n=math.log(n),
        windows=len(task),
        ambiguous=int(ambiguous.sum()),
        accuracy_unambiguous=float(correct[~ambiguous].mean()) if (~ambiguous).any() else math.nan,
        accuracy_compatible=float(eval_set.compatible[np.arange(len(task)), predicted].mean()),
        z=z.cpu().numpy(),
        task=task,
        predicted=predicted,
        **_label_metrics(model, eval_set),
    )
