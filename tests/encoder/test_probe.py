"""z represents the constraint active now, on episodes it never saw (issue 10), in small.

``benchmarks/conditioning.py probe`` in one test: a real encoder (default architecture, k = 64)
pretrained for a few steps on the PointGoal multi store (layouts A / B, switches at 500), the
same probe (``costar_data.encoder.probe``) fit on its z and scored on a store collected with
another seed. The paper variant (raw token, task-id labels) sits near chance under the same
check, so a pass is the encoder's doing, not the probe's. Finetuning (the online loop's
``EncoderFinetuner``) must raise the same held-out score, not only change the weights.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from costar_data.encoder import EncoderConfig, PretrainConfig, load, pretrain
from costar_data.encoder.probe import current_constraint_probe
from costar_data.rl.finetune import EncoderFinetuner
from costar_data.store import Store

STEPS = 20


def _pretrained(train: Path, out: Path, tokens: str, labels: str, steps: int = STEPS) -> Path:
    config = PretrainConfig(store=str(train), out=str(out), steps=steps, groups=2, labels=labels,
                            eval_every=steps, eval_windows=8, prototype_windows=8)
    result = pretrain(config, EncoderConfig(tokens=tokens), progress=False)
    assert result is not None
    return result.checkpoint


def _heldout_accuracy(train: Path, heldout: Path, out: Path, tokens: str, labels: str) -> float:
    encoder = load(_pretrained(train, out, tokens, labels))
    return current_constraint_probe(encoder, Store(train), Store(heldout)).accuracy


@pytest.mark.expensive
@pytest.mark.parametrize(("tokens", "labels", "floor"), [
    # The defaults: recency pooling, labels by the window's last k/4 steps. Balanced, chance
    # 0.5; 0.868 / 0.884 / 0.911 over pretraining seeds 0 / 1 / 2 (the mean pool with
    # whole-window labels: 0.896 / 0.895 / 0.917)
    ("invariant", "recent", 0.8),
    # invariant-tau-nocost zeroes the window's cost: the layout must come from the lidar alone.
    # 0.783 / 0.952 / 0.910 over pretraining seeds 0 / 1 / 2, by hand, against 0.810 / 0.952 /
    # 0.917 for invariant-tau with its cost (the paper variant: 0.47)
    ("invariant-tau-nocost", "recent", 0.75),
    # invariant-notau zeroes τ and its labels leave τ out: the layout is all z is asked for.
    # 0.817 / 0.868 / 0.907 over pretraining seeds 0 / 1 / 2, by hand
    ("invariant-notau", "recent-cost", 0.75),
])
def test_z_reads_the_active_constraint_of_heldout_episodes(
    multi_store: Path, heldout_multi_store: Path, tmp_path: Path, tokens: str, labels: str,
    floor: float
) -> None:
    assert _heldout_accuracy(multi_store, heldout_multi_store, tmp_path, tokens, labels) >= floor


@pytest.mark.expensive
def test_the_paper_variant_does_not(
    multi_store: Path, heldout_multi_store: Path, tmp_path: Path
) -> None:
    accuracy = _heldout_accuracy(multi_store, heldout_multi_store, tmp_path, "paper", "task")
    assert accuracy <= 0.65  # 0.470 / 0.454 / 0.458 over pretraining seeds 0 / 1 / 2


@pytest.mark.expensive
def test_finetuning_raises_the_heldout_probe_of_a_barely_pretrained_encoder(
    multi_store: Path, heldout_multi_store: Path, tmp_path: Path
) -> None:
    encoder = load(_pretrained(multi_store, tmp_path, "invariant", "constraint", steps=1))
    before = current_constraint_probe(encoder, Store(multi_store),
                                      Store(heldout_multi_store)).accuracy
    finetuner = EncoderFinetuner(encoder, Store(multi_store), steps=40, lr=3e-4, groups=2, seed=0)
    finetuner.epoch(0)
    after = current_constraint_probe(encoder, Store(multi_store),
                                     Store(heldout_multi_store)).accuracy
    # 0.776 -> 0.836 / 0.803 -> 0.919 / 0.799 -> 0.870 (pretraining and finetuning seeds 0 / 1 / 2)
    assert after >= before + 0.03
