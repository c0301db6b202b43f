import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch

from costar_data.encoder import EncoderCheckpointError, EncoderConfig, SafeTaskEncoder, load
from costar_data.encoder.checkpoint import _content_digest, save_checkpoint
from costar_data.encoder.features import Normaliser, token_dim

CONFIG = EncoderConfig(window=8, width=16, heads=2, ff_width=32, residual_hidden=16, z_dim=4,
                       tokens="paper")  # obs 5 is no env's: the raw token


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, SafeTaskEncoder]:
    torch.manual_seed(0)
    features = token_dim(5, 2)
    stats = Normaliser(np.arange(features, dtype=np.float32),
                       np.linspace(1, 3, features).astype(np.float32))
    model = SafeTaskEncoder(CONFIG, 5, 2, stats).eval()
    path = tmp_path / "encoder.pt"
    digest = save_checkpoint(path, model, metrics={"heldout_accuracy": 0.9},
                             store={"sha256": "abc"}, tasks=["PointGoal:A:tau=20"])
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()
    return path, model


def test_round_trip_is_bit_identical(saved: tuple[Path, SafeTaskEncoder]) -> None:
    path, model = saved
    loaded = load(path, expect_obs_dim=5, expect_act_dim=2)
    assert loaded.config == CONFIG and (loaded.obs_dim, loaded.act_dim) == (5, 2)
    assert loaded.hash == hashlib.sha256(path.read_bytes()).hexdigest()
    assert loaded.metadata["metrics"] == {"heldout_accuracy": 0.9}
    assert loaded.metadata["tasks"] == ["PointGoal:A:tau=20"]
    np.testing.assert_array_equal(loaded.normaliser.std, model.normaliser.std)
    tokens = torch.randn(6, 8, model.features) * 5
    mask = torch.arange(8).expand(6, 8) >= torch.tensor([0, 2, 4, 7, 8, 1]).unsqueeze(1)
    assert torch.equal(loaded.encode(tokens, mask), model.encode(tokens, mask))
    assert not loaded.training


def test_dimension_mismatch_fails_clearly(saved: tuple[Path, SafeTaskEncoder]) -> None:
    path, _ = saved
    with pytest.raises(EncoderCheckpointError, match="trained with obs_dim 5, the env has 24"):
        load(path, expect_obs_dim=24)
    with pytest.raises(EncoderCheckpointError, match="trained with act_dim 2, the env has 3"):
        load(path, expect_act_dim=3)


@pytest.mark.parametrize("content", [b"", b"not a checkpoint at all\n" * 10, "half"])
def test_truncated_or_junk_files_fail_clearly(saved, content: bytes | str) -> None:
    path, _ = saved
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if content == "half" else content)
    with pytest.raises(EncoderCheckpointError, match=f"{path}: damaged or not a torch checkpoint"):
        load(path)


def test_a_flipped_byte_never_loads_different_weights(saved) -> None:
    """torch's zip reader skips CRCs; the content checksum catches what it lets through."""
    path, model = saved
    data = path.read_bytes()
    tokens = torch.randn(3, 8, model.features)
    caught = 0
    for position in np.linspace(0, len(data) - 1, 40).astype(int):
        damaged = bytearray(data)
        damaged[position] ^= 0x10
        path.write_bytes(bytes(damaged))
        try:
            loaded = load(path)
        except EncoderCheckpointError as error:
            assert str(error).startswith(f"{path}: damaged")
            caught += 1
        else:  # a byte outside the content (zip padding) may flip harmlessly
            assert torch.equal(loaded.encode(tokens), model.encode(tokens))
    assert caught >= 30


def test_foreign_and_inconsistent_checkpoints_fail_clearly(tmp_path: Path, saved) -> None:
    path, _ = saved
    foreign = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(EncoderCheckpointError, match="not a costar-encoder/2 checkpoint"):
        load(foreign)
    payload = torch.load(path, weights_only=True)
    payload["metrics"]["heldout_accuracy"] = 1.0  # edited without re-sealing
    torch.save(payload, foreign)
    with pytest.raises(EncoderCheckpointError, match="content checksum mismatch"):
        load(foreign)
    for key, value, match in [("width", 32, "weights do not match the config"),
                              ("arch", "rnn", "bad encoder config")]:
        payload["config"][key] = value  # consistent checksum, inconsistent content
        payload["content_sha256"] = _content_digest(payload)
        torch.save(payload, foreign)
        with pytest.raises(EncoderCheckpointError, match=match):
            load(foreign)
    with pytest.raises(EncoderCheckpointError, match="no such encoder checkpoint"):
        load(tmp_path / "missing.pt")


def _legacy_checkpoint(path: Path, model: SafeTaskEncoder) -> None:
    """What save_checkpoint wrote before token layouts were recorded (costar-encoder/1)."""
    config = {k: v for k, v in dataclasses.asdict(model.config).items() if k != "tokens"}
    payload = {"format": "costar-encoder/1", "config": config, "obs_dim": model.obs_dim,
               "act_dim": model.act_dim,
               "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
               "metrics": {}, "store": {}, "tasks": [], "versions": {"torch": "2.x"}}
    payload["content_sha256"] = _content_digest(payload)
    torch.save(payload, path)


def test_a_checkpoint_of_the_old_token_layout_fails_in_one_line(tmp_path: Path) -> None:
    # A PointGoal encoder of the old format: statistics and weights of the raw 93-column token,
    # which the invariant layout no longer is.
    torch.manual_seed(0)
    old = SafeTaskEncoder(dataclasses.replace(CONFIG, tokens="paper"), 44, 2).eval()
    path = tmp_path / "old.pt"
    _legacy_checkpoint(path, old)
    with pytest.raises(EncoderCheckpointError) as caught:
        load(path, expect_obs_dim=44)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{path}: costar-encoder/1 checkpoint "
                                                      "records no token layout")
    assert "paper" in message and "legacy=True" in message
    compat = load(path, legacy=True)  # the explicit compatibility path: the paper's tokens
    assert compat.config.tokens == "paper" and compat.labels == "task"
    raw = torch.randn(2, 8, 93)
    assert torch.equal(compat.encode(raw), old.encode(raw))


def test_a_recorded_layout_that_differs_fails_in_one_line(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = SafeTaskEncoder(dataclasses.replace(CONFIG, tokens="invariant"), 44, 2)
    path = tmp_path / "encoder.pt"
    save_checkpoint(path, model, labels="constraint")
    loaded = load(path)
    assert (loaded.env, loaded.config.tokens, loaded.labels) == ("PointGoal", "invariant",
                                                                 "constraint")
    payload = torch.load(path, weights_only=True)
    payload["token_layout"]["kind"] = "paper"  # e.g. written by a version with other features
    payload["content_sha256"] = _content_digest(payload)
    torch.save(payload, path)
    with pytest.raises(EncoderCheckpointError, match=r"token layout differs from what this "
                       r"version derives \(kind 'paper' vs 'invariant'\); retrain$"):
        load(path)


def test_a_checkpoint_saved_before_recency_pooling_loads_with_the_mean(tmp_path: Path) -> None:
    # Encoders trained before pool_halflife existed pooled by the plain mean; reading them with
    # today's default of 8 would shift every z silently.
    torch.manual_seed(0)
    mean = SafeTaskEncoder(dataclasses.replace(CONFIG, pool_halflife=0.0), 5, 2).eval()
    path = tmp_path / "encoder.pt"
    save_checkpoint(path, mean)
    payload = torch.load(path, weights_only=True)
    del payload["config"]["pool_halflife"]
    payload["content_sha256"] = _content_digest(payload)
    torch.save(payload, path)
    loaded = load(path)
    assert loaded.config.pool_halflife == 0.0 and EncoderConfig().pool_halflife == 8.0
    raw = torch.randn(3, 8, token_dim(5, 2))
    assert torch.equal(loaded.encode(raw), mean.encode(raw))
