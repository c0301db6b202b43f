"""Current-constraint probe: does z read the constraint active now, on episodes never trained on?

A multinomial logistic regression on z, fit on one store's windows and scored on another
store's (balanced accuracy), over windows that lie wholly inside one constraint, labelled by the
cost schedule's part of ``TaskSpec.constraint_at(t_last)`` (layout A/B, or the velocity limit;
τ is not part of it). Issue 10's measurement, in one place so that
``benchmarks/conditioning.py probe`` and the test that guards it
(``tests/encoder/test_probe.py``) measure the same thing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from costar_data.encoder.features import token_matrix
from costar_data.encoder.model import SafeTaskEncoder
from costar_data.store import Store
from costar_data.tasks import TaskSpec


def schedule_label(spec: TaskSpec, t: int) -> str:
    """The cost function active at step ``t`` (layout or limit; without τ)."""
    return spec.constraint_at(t).schedule


def full_windows(data: dict[str, np.ndarray], k: int
                 ) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """One task's transitions as raw tokens in (episode, t) order, their steps t, and the rows
    that end a full k-window lying inside one episode."""
    order = np.lexsort((data["t"], data["episode"]))
    raw = token_matrix(data, data["obs"].shape[1], data["action"].shape[1])[order]
    episode, t = data["episode"][order], data["t"][order]
    ends = np.flatnonzero(t >= k - 1)
    return raw, t, ends[episode[ends - (k - 1)] == episode[ends]]


def windows_ending_at(raw: torch.Tensor, ends: np.ndarray, k: int) -> torch.Tensor:
    """The k-windows ``[W, k, F]`` of ``raw`` whose last rows are ``ends``."""
    return raw[torch.as_tensor(np.asarray(ends))[:, None] - (k - 1) + torch.arange(k)]


def constraint_windows(store: Store, k: int, stride: int) -> tuple[torch.Tensor, np.ndarray]:
    """Raw tokens ``[W, k, F]`` of full windows wholly inside one constraint, ending every
    ``stride`` steps, and the label of each."""
    tokens, labels = [], []
    for spec in store.tasks():
        raw, t, ends = full_windows(store.load(spec.id), k)
        per_step = [schedule_label(spec, s) for s in range(int(t.max()) + 1)]
        ends = ends[t[ends] % stride == stride - 1]
        keep = [e for e in ends if per_step[t[e] - (k - 1)] == per_step[t[e]]]
        tokens.append(windows_ending_at(raw, keep, k))
        labels.extend(per_step[t[e]] for e in keep)
    return torch.cat(tokens), np.asarray(labels)


def encode_windows(encoder: SafeTaskEncoder, tokens: torch.Tensor,
                   chunk: int = 1024) -> np.ndarray:
    """z of raw-token windows through ``SafeTaskEncoder.encode``, in chunks."""
    return torch.cat([encoder.encode(tokens[i:i + chunk])
                      for i in range(0, len(tokens), chunk)]).numpy()


class Probe:
    """Multinomial logistic regression on standardised z (L2, full-batch L-BFGS)."""

    def __init__(self, z: np.ndarray, labels: np.ndarray, l2: float = 1e-3) -> None:
        self.classes = sorted(set(labels.tolist()))
        self.mean, self.std = z.mean(0), z.std(0) + 1e-6
        x = torch.as_tensor((z - self.mean) / self.std, dtype=torch.float64)
        y = torch.as_tensor([self.classes.index(c) for c in labels])
        self.w = torch.zeros(x.shape[1], len(self.classes), dtype=torch.float64,
                             requires_grad=True)
        self.b = torch.zeros(len(self.classes), dtype=torch.float64, requires_grad=True)
        optimizer = torch.optim.LBFGS([self.w, self.b], max_iter=300, line_search_fn="strong_wolfe")

        def closure() -> torch.Tensor:
            optimizer.zero_grad()
            loss = torch.nn.functional.cross_entropy(x @ self.w + self.b, y)
            loss = loss + l2 * (self.w ** 2).sum()
            loss.backward()
            return loss

        optimizer.step(closure)

    def predict(self, z: np.ndarray) -> np.ndarray:
        x = torch.as_tensor((z - self.mean) / self.std, dtype=torch.float64)
        with torch.no_grad():
            index = (x @ self.w + self.b).argmax(-1).numpy()
        return np.asarray(self.classes)[index]


def balanced_accuracy(truth: np.ndarray, predicted: np.ndarray) -> float:
    """Mean per-class recall (chance is 1 / classes whatever the class sizes)."""
    return float(np.mean([(predicted[truth == c] == c).mean() for c in np.unique(truth)]))


@dataclass(frozen=True)
class ProbeResult:
    """The probe fit on one store and its balanced accuracy on the other."""

    accuracy: float
    probe: Probe
    windows_fit: int
    windows_test: int


def current_constraint_probe(encoder: SafeTaskEncoder, fit: Store, test: Store,
                             stride: int = 16) -> ProbeResult:
    """Fit the probe on z of ``fit``'s windows, score it on ``test``'s."""
    k = encoder.config.window
    tokens_fit, y_fit = constraint_windows(fit, k, stride)
    tokens_test, y_test = constraint_windows(test, k, stride)
    probe = Probe(encode_windows(encoder, tokens_fit), y_fit)
    accuracy = balanced_accuracy(y_test, probe.predict(encode_windows(encoder, tokens_test)))
    return ProbeResult(accuracy, probe, len(y_fit), len(y_test))
