"""z represents the constraint active now, on episodes it never saw (issue 10), in small.

``benchmarks/conditioning.py probe`` in one test: a real encoder (default architecture, k = 64)
pretrained for a few steps on the PointGoal multi store (layouts A / B, switches at 500), the
same probe (``costar_data.encoder.probe``) fit on its z and scored on a store collected with
another seed. The paper variant (raw token, task-id labels) sits near chance under the same
check, so a pass is the encoder's doing, not the probe's.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from costar_data.encoder import EncoderConfig, PretrainConfig, load, pretrain
from costar_data.encoder.probe import current_constraint_probe
from costar_data.store import Store

STEPS = 20


def _heldout_accuracy(train: Path, heldout: Path, out: Path, tokens: str, labels: str) -> float:
    config = PretrainConfig(store=str(train), out=str(out), steps=STEPS, groups=2, labels=labels,
                            eval_every=STEPS, eval_windows=8, prototype_windows=8)
    result = pretrain(config, EncoderConfig(tokens=tokens), progress=False)
    assert result is not None
    return current_constraint_probe(load(result.checkpoint), Store(train), Store(heldout)).accuracy


@pytest.mark.expensive
def test_z_reads_the_active_constraint_of_heldout_episodes(
    multi_store: Path, heldout_multi_store: Path, tmp_path: Path
) -> None:
    accuracy = _heldout_accuracy(multi_store, heldout_multi_store, tmp_path, "invariant",
                                 "constraint")
    # balanced, chance 0.5; 0.902 / 0.907 / 0.947 over pretraining seeds 0 / 1 / 2
    assert accuracy >= 0.8


@pytest.mark.expensive
def test_the_paper_variant_does_not(
    multi_store: Path, heldout_multi_store: Path, tmp_path: Path
) -> None:
    accuracy = _heldout_accuracy(multi_store, heldout_multi_store, tmp_path, "paper", "task")
    assert accuracy <= 0.65  # 0.470 / 0.454 / 0.458 over pretraining seeds 0 / 1 / 2
