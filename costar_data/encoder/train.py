"""Contrastive pretraining of the Safe Task Encoder, top to bottom.

config → store → window sampler (split by episode, normalised once) → model → loop of
``contrastive_step`` with periodic held-out evaluation → checkpoint, metrics CSV, plots.
``contrastive_step`` is the one update rule; the online loop's finetuning calls it too. Under
``torchrun`` the same loop runs on every rank with a DDP-wrapped model (``distributed.py``).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from costar_data.encoder import distributed
from costar_data.encoder.checkpoint import save_checkpoint
from costar_data.encoder.config import EncoderConfig, PretrainConfig
from costar_data.encoder.data import open_store, store_fingerprint, store_sampler
from costar_data.encoder.errors import EncoderDataError
from costar_data.encoder.evaluate import EvalResult, EvalSet, confusions, evaluate
from costar_data.encoder.infonce import info_nce
from costar_data.encoder.model import SafeTaskEncoder
from costar_data.encoder.report import plot_curves, plot_projection, write_metrics
from costar_data.encoder.windows import PairBatch, WindowSampler

CHECKPOINT_NAME = "encoder.pt"


@dataclass(frozen=True)
class StepStats:
    """Scalars of one contrastive step (train batch)."""

    loss: float  # InfoNCE loss
    mi_bound: float  # log N − loss
    accuracy: float  # in-batch retrieval: anchor's most similar positive is its own


def contrastive_step(
    model: SafeTaskEncoder | DistributedDataParallel, optimizer: torch.optim.Optimizer,
    batch: PairBatch,
) -> StepStats:
    """One InfoNCE update on ``batch`` (anchors and positives encoded in a single pass); a DDP
    ``model`` averages the gradients over ranks during backward."""
    encoder = model.module if isinstance(model, DistributedDataParallel) else model
    model.train()
    tokens = torch.stack([batch.anchor.tokens, batch.positive.tokens])
    mask = torch.stack([batch.anchor.mask, batch.positive.mask])
    z = model(tokens, mask)
    result = info_nce(z[0], z[1], encoder.config.temperature)
    optimizer.zero_grad(set_to_none=True)
    result.loss.backward()
    optimizer.step()
    return StepStats(float(result.loss.detach()), result.mi_bound, float(result.accuracy))


@dataclass(frozen=True)
class PretrainResult:
    """Where a run wrote its outputs and how it ended."""

    checkpoint: Path
    hash: str  # sha256 of the checkpoint
    metrics_csv: Path
    plots: tuple[Path, Path]  # training curves, PCA of held-out z
    final: EvalResult
    metrics: dict[str, object]  # what the checkpoint's ``metrics`` holds
    summary: str  # the one-line summary the CLI prints


def resolve_device(name: str) -> torch.device:
    """'auto' → cuda when available; asking for cuda without one is an error, not a fallback."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise EncoderDataError("device = 'cuda': no CUDA device is available (use cpu or auto)")
    return torch.device(name)


def _eval_row(result: EvalResult) -> dict[str, float]:
    row = {"heldout_accuracy": result.accuracy, "heldout_loss": result.loss,
           "heldout_mi_bound": result.mi_bound}
    if not math.isnan(result.label_accuracy):
        row |= {"heldout_label_accuracy": result.label_accuracy,
                "heldout_label_mi_bound": result.label_mi_bound}
    return row


def _final_metrics(final: EvalResult, config: PretrainConfig, sampler: WindowSampler, n: int,
                   elapsed: float, last: dict[str, float]) -> dict[str, object]:
    return {
        "steps": config.steps, "elapsed_s": elapsed, "batch_tasks": n,
        "train_episodes": sampler.episodes("train"),
        "heldout_episodes": sampler.episodes("heldout"),
        "train_loss": last["loss"], "train_mi_bound": last["mi_bound"], "log_n": math.log(n),
        "heldout_accuracy": final.accuracy, "chance": final.chance,
        "heldout_loss": final.loss, "heldout_mi_bound": final.mi_bound,
        "heldout_log_n": final.log_n, "heldout_windows": final.windows,
        "ambiguous_windows": final.ambiguous,
        "heldout_accuracy_unambiguous": final.accuracy_unambiguous,
        "heldout_accuracy_compatible": final.accuracy_compatible,
        "heldout_errors": int((final.predicted != final.task).sum()),
        "heldout_confusions": confusions(final, sampler.task_ids),
        "labels": config.labels, "n_labels": sampler.n_labels,
        "heldout_label_accuracy": final.label_accuracy,
        "heldout_label_mi_bound": final.label_mi_bound, "heldout_label_log_n": final.label_log_n,
        "pretrain_config": asdict(config),
    }


def pretrain(
    config: PretrainConfig, model_config: EncoderConfig | None = None, progress: bool = True
) -> PretrainResult | None:
    """Pretrain on ``config.store``; write checkpoint, metrics CSV and plots to ``config.out``.

    Under ``torchrun --nproc_per_node N`` (N > 1) every rank trains a DDP replica on its own
    window draws; only rank 0 evaluates, writes and returns the result, other ranks return None.
    """
    ranks = distributed.from_env()
    with distributed.process_group(ranks, resolve_device(config.device)) as device:
        return _pretrain(config, model_config or EncoderConfig(), progress, ranks, device)


def _pretrain(config: PretrainConfig, model_config: EncoderConfig, progress: bool,
              ranks: distributed.Ranks | None, device: torch.device) -> PretrainResult | None:
    started = time.perf_counter()
    if model_config.tokens.endswith("-notau") and config.labels != "recent-cost":
        raise EncoderDataError(f"labels = {config.labels!r}: {model_config.tokens} tokens do "
                               f"not show τ, so tasks that differ only by τ cannot be told "
                               f"apart; use labels = 'recent-cost'")
    store = open_store(config.store, skip_damaged=config.skip_damaged)
    damaged = store.catalog().damaged
    if ranks is None or ranks.main:
        for name, problem in damaged.items():
            print(f"{config.store}: left out damaged segment {name}: {problem}", file=sys.stderr)
    tasks, sampler = store_sampler(store, model_config.window, config.heldout_fraction,
                                   config.seed, device=device, tokens=model_config.tokens,
                                   labels=config.labels)
    n = config.batch_tasks or sampler.n_labels
    if n > sampler.n_labels:
        raise EncoderDataError(
            f"batch_tasks = {n}: the store {config.store} has only {sampler.n_labels} "
            f"{'tasks' if config.labels == 'task' else 'constraint labels'}"
        )
    torch.manual_seed(config.seed)
    model = SafeTaskEncoder(model_config, sampler.obs_dim, sampler.act_dim, sampler.normaliser,
                            env=tasks[0].env)
    model.labels = config.labels
    model.to(device)
    replica = distributed.wrap(model, ranks, device)  # `model` itself in a single process
    draws = distributed.rank_generator(ranks, config.seed, device)
    main, world = ranks is None or ranks.main, 1 if ranks is None else ranks.world_size
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr,
                                  weight_decay=config.weight_decay)
    schedule = (torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, config.steps)
                if config.lr_schedule == "cosine" else None)
    eval_set = EvalSet.draw(sampler, tasks, config.prototype_windows, config.eval_windows,
                            config.seed)
    history: list[dict[str, float]] = []
    final: EvalResult | None = None
    bar = tqdm(range(1, config.steps + 1), desc="pretrain", disable=not (progress and main),
               dynamic_ncols=True)
    for step in bar:
        lr = optimizer.param_groups[0]["lr"]  # the rate this step is taken at
        stats = contrastive_step(replica, optimizer, sampler.sample_pairs(config.groups, n, draws))
        if schedule is not None:
            schedule.step()
        row = {"step": step, "elapsed_s": time.perf_counter() - started, "lr": lr,
               "loss": stats.loss,
               "mi_bound": stats.mi_bound, "batch_accuracy": stats.accuracy}
        if main and (step % config.eval_every == 0 or step == config.steps):
            final = evaluate(model, eval_set)
            row |= _eval_row(final)
        history.append(row)
        bar.set_postfix(loss=f"{stats.loss:.3f}", mi=f"{stats.mi_bound:.2f}/{math.log(n):.2f}",
                        acc="-" if final is None else f"{final.accuracy:.2f}", refresh=False)
    if not main:
        return None
    assert final is not None  # the last step always evaluates
    elapsed = time.perf_counter() - started

    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = _final_metrics(final, config, sampler, n, elapsed, history[-1]) | {"ranks": world}
    checkpoint = out / CHECKPOINT_NAME
    digest = save_checkpoint(checkpoint, model, metrics=metrics,
                             store=store_fingerprint(config.store, skip=damaged),
                             tasks=[task.id for task in tasks], labels=config.labels)
    metrics_csv, curves, projection = out / "metrics.csv", out / "curves.png", out / "z_pca.png"
    write_metrics(metrics_csv, history)
    plot_curves(curves, history, math.log(n), final)
    plot_projection(projection, final, sampler.task_ids)
    rest = ("" if math.isnan(final.accuracy_unambiguous)
            else f", {final.accuracy_unambiguous:.3f} on the rest")
    where = device.type + (f", {world} ranks" if world > 1 else "")
    by_label = ("" if math.isnan(final.label_accuracy) else
                f"; {sampler.n_labels} constraint labels: held-out accuracy "
                f"{final.label_accuracy:.3f}, MI bound {final.label_mi_bound:.2f} of log N "
                f"{final.label_log_n:.2f}")
    summary = (
        f"pretrained {model_config.arch}{'' if model_config.residual else ' (no residual)'} on "
        f"{sampler.n_tasks} {tasks[0].env} tasks ({model_config.tokens} tokens, {config.labels} "
        f"labels), {config.steps} steps in {elapsed:.0f} s ({where}): held-out task accuracy "
        f"{final.accuracy:.3f} (chance {final.chance:.3f}; "
        f"{final.ambiguous}/{final.windows} windows ambiguous{rest}), MI bound "
        f"{final.mi_bound:.2f} of log N {final.log_n:.2f}{by_label}; wrote {checkpoint} "
        f"(sha256 {digest[:12]})"
    )
    return PretrainResult(checkpoint, digest, metrics_csv, (curves, projection), final, metrics,
                          summary)
