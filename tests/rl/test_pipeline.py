"""The whole pipeline, tiny: committed example store → pretrain → finetune (COSTAR and MCRPO,
appending to a copy of the store) → costar-eval side by side."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from costar_data.encoder import EncoderConfig, PretrainConfig, pretrain
from costar_data.rl.config import RLConfig
from costar_data.rl.evaluation.cli import main as eval_main
from costar_data.rl.loop import LoopConfig, train
from costar_data.store import Store
from costar_data.store.verify import verify_store

EXAMPLE = Path(__file__).parents[2] / "datasets" / "example"


@pytest.mark.expensive
def test_collect_pretrain_finetune_eval(tmp_path):
    store = tmp_path / "store"
    shutil.copytree(EXAMPLE, store)
    offline = Store(store).episodes().num_rows
    result = pretrain(PretrainConfig(store=str(store), out=str(tmp_path / "enc"), steps=4,
                                     eval_every=4, eval_windows=8, prototype_windows=8,
                                     groups=2),
                      EncoderConfig(window=16, width=16, heads=2, layers=1, ff_width=32,
                                    z_dim=8, residual_hidden=16), progress=False)
    rl = RLConfig(steps_per_epoch=2000, update_iters=1, hidden_sizes=(32, 32))
    runs = []
    for algo in ("costar", "mcrpo"):
        cfg = LoopConfig(store=str(store), encoder=str(result.checkpoint), algo=algo,
                         env="PointGoal", steps=2000, envs=2, out=str(tmp_path / algo),
                         progress=False, rl=rl)
        runs.append(train(cfg).out)

    episodes = Store(store).episodes()
    assert episodes.num_rows == offline + 2 * 2  # each run: 2 envs × one 1000-step episode
    assert all(r.problem is None for r in verify_store(store))
    online = episodes.filter(episodes.column("generation").to_numpy() == 1)
    assert set(online.column("encoder_hash").to_pylist()) - {None, ""} == {result.hash}

    out = tmp_path / "eval"
    assert eval_main(["--run", *map(str, runs), "--suite", "ood-cost", "--episodes", "2",
                      "--envs", "2", "--out", str(out)]) == 0
    pooled = json.loads((out / "eval.json").read_text())["pooled"]
    assert {(r["method"], r["episodes"]) for r in pooled} == {("costar", 2), ("mcrpo", 2)}
    assert (out / "training_curves.png").stat().st_size > 0
