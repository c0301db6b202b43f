"""Configuration dataclasses of the encoder and its pretraining run.

Every field carries its help text in ``metadata["help"]``; ``costar-pretrain-encoder`` builds its
flags from these, so the CLI and the library never drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

ARCHS = ("transformer", "mlp")
DEVICES = ("auto", "cpu", "cuda")
TOKENS = ("paper", "invariant", "invariant-tau", "invariant-tau-nocost",
          "invariant-notau")  # see tokens.py
DEFAULT_TOKENS = "invariant"
LABELS = ("task", "constraint", "recent", "recent-cost")  # contrastive labels; see windows.py
LR_SCHEDULES = ("constant", "cosine")


def _field(default: Any, help: str, **extra: Any) -> Any:
    return field(default=default, metadata={"help": help, **extra})


def _require(condition: bool, name: str, expected: str, value: object) -> None:
    if not condition:
        raise ValueError(f"{name} = {value!r}: expected {expected}")


@dataclass(frozen=True)
class EncoderConfig:
    """Architecture of the Safe Task Encoder; saved in every checkpoint.

    Defaults follow the COSTAR paper where it gives a number (k = 64) and are otherwise small,
    for CPU pretraining.
    """

    window: int = _field(64, "k: transitions per context window (paper: 64)")
    arch: str = _field(
        "transformer",
        "'transformer' (the paper's encoder) or 'mlp' (ablation: an MLP over the flattened window)",
        choices=ARCHS,
    )
    residual: bool = _field(
        True, "the safe residual block E2, an MLP over the window's (cost, τ) added to z"
    )
    width: int = _field(32, "token embedding and transformer model width (64 with 4 heads and "
                            "ff_width 128 until 2026-12-17: the same probe accuracy and switch "
                            "latency, and ~1.7x the online call's time: "
                            "benchmarks/results/conditioning.md, encoder-call.md)")
    heads: int = _field(2, "attention heads per transformer layer (must divide width)")
    layers: int = _field(1, "transformer encoder layers (2: the same probe accuracy and "
                            "switch latency, a higher train-suite task accuracy, and an "
                            "online loop ~15 %% slower: benchmarks/results/conditioning.md, "
                            "loop.md)")
    pool_halflife: float = _field(
        8.0, "pooling of the transformer's tokens into h: each token weighted by "
             "2^(-age/halflife), age in steps before the window's last; 0 is the masked mean "
             "(the default until 2026-12-21). With 'recent' labels z follows a constraint "
             "switch in ~15 steps instead of 20-40, at the same probe accuracy "
             "(benchmarks/results/conditioning-pool.md). The 'mlp' ablation pools nothing")
    ff_width: int = _field(64, "hidden width of each transformer layer's feed-forward block")
    mlp_hidden: int = _field(256, "hidden width of the 'mlp' architecture's two hidden layers")
    residual_hidden: int = _field(64, "hidden width of the safe residual block E2")
    z_dim: int = _field(16, "size of the task representation z")
    dropout: float = _field(0.0, "dropout inside the transformer layers")
    temperature: float = _field(
        0.1, "InfoNCE temperature of the cosine similarity; kept so finetuning uses the same loss"
    )
    tokens: str = _field(
        DEFAULT_TOKENS,
        "token features derived from the raw transition: 'invariant' (world-frame hazard lidar "
        "on Goal envs, speed-by-cost histogram on Velocity envs), 'invariant-tau' (the same "
        "plus Fourier features of tau; a variant), 'invariant-tau-nocost' (the same with the "
        "window's cost zeroed, so z never sees a cost event; a variant for Goal envs, whose "
        "layout the lidar shows), 'invariant-notau' ('invariant' with tau zeroed, so z "
        "cannot carry tau and stays in range at thresholds training never had; pretrain it "
        "with --labels recent-cost; on PointGoal, with the budget beside z and Sauté's "
        "reward, cost then followed tau on 3 of 3 seeds at 4M steps, 2 of 3 at 8M as the "
        "return rose: tau-behaviour-saute-cost0.3-costar-notau-PointGoal-4m.md, -8m.md) or "
        "'paper' (raw concat)",
        choices=TOKENS,
    )

    def __post_init__(self) -> None:
        _require(self.window >= 1, "window", "an integer >= 1", self.window)
        _require(self.tokens in TOKENS, "tokens", f"one of {', '.join(TOKENS)}", self.tokens)
        _require(self.arch in ARCHS, "arch", f"one of {', '.join(ARCHS)}", self.arch)
        for name in ("width", "heads", "layers", "ff_width", "mlp_hidden", "residual_hidden",
                     "z_dim"):
            value = getattr(self, name)
            _require(value >= 1, name, "an integer >= 1", value)
        _require(self.width % self.heads == 0, "heads", f"a divisor of width={self.width}",
                 self.heads)
        _require(self.pool_halflife >= 0, "pool_halflife", "a number >= 0 (0: the mean)",
                 self.pool_halflife)
        _require(0.0 <= self.dropout < 1.0, "dropout", "a number in [0, 1)", self.dropout)
        _require(self.temperature > 0, "temperature", "a number > 0", self.temperature)


@dataclass(frozen=True)
class PretrainConfig:
    """One pretraining run of ``costar-pretrain-encoder``; the model's shape is EncoderConfig."""

    store: str = _field("datasets/example", "store directory to read transitions from")
    out: str = _field("runs/encoder", "output directory: checkpoint, metrics CSV and plots")
    steps: int = _field(500, "optimiser steps")
    batch_tasks: int | None = _field(
        None, "N: distinct labels (tasks, or constraints) per InfoNCE problem (default: all)"
    )
    labels: str = _field(
        "recent",
        "contrastive labels: 'recent' (the cost function and τ active over the window's last "
        "k/4 steps; a window that crossed a switch less than k/4 steps ago is not drawn; "
        "positives from different episodes: with recency pooling z follows a switch sooner), "
        "'constraint' (the same over the whole window; the default until 2026-12-21) or "
        "'task' (the paper's: the task id, any window, positives from any episode) or "
        "'recent-cost' ('recent' with tau left out: the cost function alone, for "
        "--tokens invariant-notau, where tau is given to the policy beside z)",
        choices=LABELS,
    )
    groups: int = _field(
        8, "independent InfoNCE problems per step, each N tasks × 2 windows (batch = 2·N·groups)"
    )
    lr: float = _field(
        3e-3, "AdamW learning rate (the peak, under a cosine schedule); 3e-3 since 2026-12-25, "
        "1e-3 before (at 500 steps 3e-3 reads the train suite's held-out tasks at 0.99 instead "
        "of 0.86-0.99, at the same current-constraint probe accuracy)"
    )
    lr_schedule: str = _field(
        "constant", "'constant' or 'cosine' (decays lr to 0 over the steps; at 500 steps and "
        "lr 3e-3 it read the train suite's held-out tasks at 0.91-0.97 against constant's "
        "0.99, results/conditioning-lr.md)",
        choices=LR_SCHEDULES,
    )
    weight_decay: float = _field(1e-4, "AdamW weight decay")
    heldout_fraction: float = _field(
        0.25, "fraction of each task's episodes held out for evaluation (at least one)"
    )
    eval_every: int = _field(50, "steps between held-out evaluations")
    eval_windows: int = _field(64, "held-out query windows per task (even, for held-out pairs)")
    prototype_windows: int = _field(
        64, "training windows per task averaged into the task prototypes used for accuracy"
    )
    seed: int = _field(0, "seed of the episode split, the initial weights and the window draws")
    device: str = _field("auto", "'cpu', 'cuda' or 'auto' (cuda when available)", choices=DEVICES)
    skip_damaged: bool = _field(
        False, "train without the store's damaged segments (each named on stderr) instead of "
        "stopping at the first; the checkpoint's store fingerprint counts only the segments read"
    )

    def __post_init__(self) -> None:
        _require(self.steps >= 1, "steps", "an integer >= 1", self.steps)
        _require(self.batch_tasks is None or self.batch_tasks >= 2, "batch_tasks",
                 "an integer >= 2 (InfoNCE needs negatives)", self.batch_tasks)
        _require(self.groups >= 1, "groups", "an integer >= 1", self.groups)
        _require(self.labels in LABELS, "labels", f"one of {', '.join(LABELS)}", self.labels)
        _require(self.lr > 0, "lr", "a number > 0", self.lr)
        _require(self.lr_schedule in LR_SCHEDULES, "lr_schedule",
                 f"one of {', '.join(LR_SCHEDULES)}", self.lr_schedule)
        _require(self.weight_decay >= 0, "weight_decay", "a number >= 0", self.weight_decay)
        _require(0 < self.heldout_fraction < 1, "heldout_fraction", "a number in (0, 1)",
                 self.heldout_fraction)
        _require(self.eval_every >= 1, "eval_every", "an integer >= 1", self.eval_every)
        _require(self.eval_windows >= 2 and self.eval_windows % 2 == 0, "eval_windows",
                 "an even integer >= 2", self.eval_windows)
        _require(self.prototype_windows >= 1, "prototype_windows", "an integer >= 1",
                 self.prototype_windows)
        _require(self.device in DEVICES, "device", f"one of {', '.join(DEVICES)}", self.device)
