"""Pretraining on real stores written by the real collector (real MuJoCo episodes)."""

from __future__ import annotations

import csv
import hashlib
from dataclasses import replace
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from costar_data.collect.collector import collect_all
from costar_data.collect.recipe import Recipe
from costar_data.encoder import (
    EncoderConfig,
    PretrainConfig,
    PretrainResult,
    load,
    pretrain,
    store_fingerprint,
)
from costar_data.envs import env_id
from costar_data.store import Store


def _pretrain(store: Path, out: Path, model: EncoderConfig, steps: int = 60,
              lr_schedule: str = "constant") -> PretrainResult:
    config = PretrainConfig(store=str(store), out=str(out), steps=steps, groups=4, lr=3e-3,
                            lr_schedule=lr_schedule, eval_every=steps // 2, eval_windows=32,
                            prototype_windows=32)
    return pretrain(config, model, progress=False)


@pytest.fixture(scope="module")
def trained(train_store: Path, small_config: EncoderConfig,
            tmp_path_factory: pytest.TempPathFactory) -> PretrainResult:
    return _pretrain(train_store, tmp_path_factory.mktemp("run"), small_config)


def test_loss_falls_and_heldout_accuracy_rises_well_above_chance(trained: PretrainResult) -> None:
    rows = list(csv.DictReader(trained.metrics_csv.open()))
    assert len(rows) == 60
    first = np.mean([float(r["loss"]) for r in rows[:5]])
    last = np.mean([float(r["loss"]) for r in rows[-5:]])
    assert last < 0.5 * first
    final = trained.final
    assert final.chance == 0.25 and final.accuracy >= 0.65  # 0.76-0.84 over seeds 0-2
    # Constraint labels (the default) split each A>B@500 task into its A and B halves on
    # purpose, so the MI bound that measures what training optimises is the label-level one.
    assert final.label_mi_bound > 0.3 * final.label_log_n
    assert final.ambiguous == 0  # train-suite tasks differ in τ over every span
    assert [r["heldout_accuracy"] != "" for r in rows].count(True) == 2


def test_cosine_schedule_decays_the_rate_to_zero_while_the_loss_falls(
    train_store: Path, small_config: EncoderConfig, tmp_path: Path
) -> None:
    result = _pretrain(train_store, tmp_path, small_config, lr_schedule="cosine")
    rows = list(csv.DictReader(result.metrics_csv.open()))
    rates = np.array([float(r["lr"]) for r in rows])
    assert rates[0] == 3e-3 and (np.diff(rates) < 0).all() and rates[-1] < 0.01 * rates[0]
    loss = np.array([float(r["loss"]) for r in rows])
    assert loss[-5:].mean() < 0.5 * loss[:5].mean()
    assert result.final.accuracy >= 0.65


def test_outputs_checkpoint_plots_and_fingerprint(
    trained: PretrainResult, train_store: Path, small_config: EncoderConfig
) -> None:
    obs_dim = gymnasium.make(env_id("PointGoal")).observation_space.shape[0]
    encoder = load(trained.checkpoint, expect_obs_dim=obs_dim, expect_act_dim=2)
    assert encoder.hash == trained.hash == hashlib.sha256(
        trained.checkpoint.read_bytes()).hexdigest()
    assert encoder.config == small_config
    assert encoder.metadata["store"] == store_fingerprint(train_store)
    assert encoder.metadata["store"]["segments"] >= 1
    assert encoder.metadata["metrics"]["heldout_accuracy"] == trained.final.accuracy
    assert sorted(encoder.metadata["tasks"]) == sorted(t.id for t in Store(train_store).tasks())
    for plot in trained.plots:
        assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plot.stat().st_size > 10_000
    windows = list(Store(train_store).windows(small_config.window, stride=500))[:6]
    batch = {name: np.stack([w[name] for w in windows]) for name in
             ("obs", "action", "reward", "next_obs", "cost", "threshold")}
    z = encoder.encode(batch)
    assert z.shape == (6, small_config.z_dim) and bool(z.isfinite().all())


def test_multi_suite_tasks_are_separated_above_chance(
    multi_store: Path, tmp_path: Path, small_config: EncoderConfig
) -> None:
    result = _pretrain(multi_store, tmp_path, small_config)
    final = result.final
    assert final.chance == 0.125
    assert final.accuracy >= 1.5 * final.chance  # 0.23-0.33 over seeds 0-2 in 60 steps
    # Most multi windows coincide with another task (A vs A>B@500 before step 500, ...), so
    # no encoder gets them all; but it should name a task whose cost function matches the
    # window's far more often than the ~0.25 a random guess among 8 would.
    assert 0.5 * final.windows < final.ambiguous < final.windows
    assert final.accuracy_compatible >= 0.45  # 0.54-0.58 over seeds 0-2


@pytest.fixture(scope="module")
def close_tau_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two tasks 0.2 apart in τ (the train suite's confusable pair) and one at the top of its
    range, so that the normalised τ column spans 20–30 as it does on the train suite."""
    root = tmp_path_factory.mktemp("close-tau-store")
    tasks = ("PointGoal:A>B@500:tau=20.2", "PointGoal:A>B@500:tau=20.4",
             "PointGoal:A>B@500:tau=29.8")
    collect_all(Recipe(env="PointGoal", workers=1, store=str(root), tasks=tasks, episodes=3),
                progress=False)
    return root


def test_invariant_tau_tells_thresholds_0_2_apart_where_the_plain_token_cannot(
    close_tau_store: Path, small_config: EncoderConfig, tmp_path: Path
) -> None:
    # τ 20.2 vs 20.4 are most of the default token's train-suite confusions (conditioning.md).
    # The same pretraining, once per layout: only the τ Fourier features make them separable.
    # Pretraining seeds 0-2, by hand: invariant 0.73 / 0.66 / 0.71,
    # invariant-tau 1.00 / 1.00 / 0.99.
    accuracy, metrics = {}, {}
    for tokens in ("invariant", "invariant-tau"):
        model = replace(small_config, tokens=tokens)
        result = _pretrain(close_tau_store, tmp_path / tokens, model)
        accuracy[tokens] = result.final.accuracy
        metrics[tokens] = load(result.checkpoint).metadata["metrics"]
    assert accuracy["invariant-tau"] >= 0.9, accuracy
    assert accuracy["invariant-tau"] >= accuracy["invariant"] + 0.2, accuracy
    # the plain token's errors: the close pair, as the checkpoint's confusion list says
    plain = metrics["invariant"]
    assert plain["heldout_errors"] == round((1 - accuracy["invariant"]) * plain["heldout_windows"])
    worst = plain["heldout_confusions"][0]
    assert {worst["true"], worst["predicted"]} == {"PointGoal:A>B@500:tau=20.2",
                                                   "PointGoal:A>B@500:tau=20.4"}
    assert sum(row["windows"] for row in plain["heldout_confusions"]) <= plain["heldout_errors"]
