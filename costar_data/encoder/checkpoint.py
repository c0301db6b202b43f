"""Encoder checkpoints: one ``torch.save`` file the online loop loads, checked on the way in.

The file holds a plain dict (loaded with ``weights_only=True``, so no code runs on load):
``format``, ``config`` (EncoderConfig fields, ``tokens`` among them), ``obs_dim``, ``act_dim``,
``env``, ``token_layout`` (``TokenLayout.describe()``: kind, env, raw and derived widths),
``labels`` (the contrastive labels of training), ``state_dict`` (the weights and the
normalisation statistics ``feature_mean`` / ``feature_std`` of the derived tokens),
``metrics``, ``store`` (fingerprint of the data it was trained on), ``tasks`` (task ids),
``versions`` and ``content_sha256``. The last is a digest of everything else, checked on load:
torch's zip reader does not verify CRCs, so without it a flipped byte in the weights would load
silently. The file's own sha256 is the encoder hash that rollouts written by the online loop
are tagged with.

Format ``costar-encoder/1`` recorded no token layout; its statistics and weights are of the
paper's raw tokens. ``load`` refuses it with one line (a model that reads it with another layout
would mis-read every feature silently), unless asked to with ``legacy=True``, which loads it as
``tokens="paper"``. A checkpoint whose recorded layout differs from the one this code derives
for its config is refused the same way. A config saved before ``pool_halflife`` existed loads
with 0, the masked mean those encoders were trained with (not today's default).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import torch

from costar_data.encoder.config import EncoderConfig
from costar_data.encoder.errors import EncoderCheckpointError
from costar_data.encoder.model import SafeTaskEncoder

FORMAT = "costar-encoder/2"
LEGACY_FORMAT = "costar-encoder/1"  # before token layouts were recorded: raw (paper) tokens
_KEYS = ("format", "config", "obs_dim", "act_dim", "env", "token_layout", "labels", "state_dict",
         "metrics", "store", "tasks", "content_sha256")
_LEGACY_KEYS = ("format", "config", "obs_dim", "act_dim", "state_dict", "metrics", "store",
                "tasks", "content_sha256")


def _content_digest(payload: dict[str, Any]) -> str:
    """sha256 over the metadata (canonical JSON) and every tensor's key, dtype, shape and bytes."""
    digest = hashlib.sha256()
    meta = {key: value for key, value in payload.items()
            if key not in ("state_dict", "content_sha256")}
    digest.update(json.dumps(meta, sort_keys=True, default=str).encode())
    state = payload["state_dict"]
    if not isinstance(state, dict):
        raise TypeError("state_dict is not a dict")
    for key in sorted(state):
        tensor = state[key].detach().cpu().contiguous()
        digest.update(f"\0{key}\0{tensor.dtype}\0{tuple(tensor.shape)}\0".encode())
        digest.update(tensor.view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def save_checkpoint(
    path: str | Path,
    model: SafeTaskEncoder,
    *,
    metrics: dict[str, Any] | None = None,
    store: dict[str, Any] | None = None,
    tasks: list[str] | None = None,
    labels: str | None = None,
) -> str:
    """Write ``model`` atomically (temp file + rename) and return the file's sha256.

    ``labels``: the contrastive labels the model was trained with (default: ``model.labels``).
    """
    path = Path(path)
    payload = {
        "format": FORMAT,
        "config": dataclasses.asdict(model.config),
        "obs_dim": model.obs_dim,
        "act_dim": model.act_dim,
        "env": model.env,
        "token_layout": model.layout.describe(),
        "labels": labels if labels is not None else model.labels,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "metrics": metrics or {},
        "store": store or {},
        "tasks": list(tasks or []),
        "versions": {"torch": str(torch.__version__)},
    }
    payload["content_sha256"] = _content_digest(payload)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return hashlib.sha256(data).hexdigest()


def _read(path: Path, legacy: bool) -> tuple[dict[str, Any], str]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise EncoderCheckpointError(f"{path}: no such encoder checkpoint") from None
    except OSError as error:
        raise EncoderCheckpointError(f"{path}: cannot read ({error.strerror})") from None
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception:  # torch raises many kinds on damaged bytes, worded for its internals
        raise EncoderCheckpointError(
            f"{path}: damaged or not a torch checkpoint: expected an encoder checkpoint "
            f"({FORMAT}, written by costar-pretrain-encoder); torch cannot load its "
            f"{len(data)} bytes"
        ) from None
    found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
    if found == LEGACY_FORMAT and not legacy:
        raise EncoderCheckpointError(
            f"{path}: {LEGACY_FORMAT} checkpoint records no token layout (it was trained on the "
            f"paper's raw tokens; this version derives '{EncoderConfig().tokens}' tokens by "
            f"default); retrain it, or load it as tokens='paper' with load(..., legacy=True)"
        )
    if found not in (FORMAT, LEGACY_FORMAT):
        raise EncoderCheckpointError(f"{path}: not a {FORMAT} checkpoint (format {found!r})")
    missing = [key for key in (_KEYS if found == FORMAT else _LEGACY_KEYS) if key not in payload]
    if missing:
        raise EncoderCheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    try:
        intact = _content_digest(payload) == payload["content_sha256"]
    except (TypeError, AttributeError, RuntimeError):
        intact = False
    if not intact:
        raise EncoderCheckpointError(f"{path}: damaged checkpoint (content checksum mismatch)")
    return payload, hashlib.sha256(data).hexdigest()


def _check_dim(path: Path, name: str, found: object, expected: int | None) -> int:
    if not isinstance(found, int) or found < 1:
        raise EncoderCheckpointError(f"{path}: {name} = {found!r}, expected a positive integer")
    if expected is not None and found != expected:
        raise EncoderCheckpointError(
            f"{path}: encoder was trained with {name} {found}, the env has {expected}"
        )
    return found


def load(
    path: str | Path,
    expect_obs_dim: int | None = None,
    expect_act_dim: int | None = None,
    device: str | torch.device = "cpu",
    legacy: bool = False,
) -> SafeTaskEncoder:
    """Load an encoder for inference (eval mode) or finetuning.

    Args:
        path: checkpoint written by ``save_checkpoint`` / ``costar-pretrain-encoder``.
        expect_obs_dim, expect_act_dim: the env's sizes; a mismatch raises.
        device: where to put the model.
        legacy: accept a ``costar-encoder/1`` checkpoint (no recorded token layout) and load it
            with the paper's raw tokens, which is what it was trained on.

    Raises:
        EncoderCheckpointError: missing, damaged, foreign or mismatched checkpoint, or one
            whose token layout is not the one this code derives (one line saying what differs).
    """
    path = Path(path)
    payload, digest = _read(path, legacy)
    obs_dim = _check_dim(path, "obs_dim", payload["obs_dim"], expect_obs_dim)
    act_dim = _check_dim(path, "act_dim", payload["act_dim"], expect_act_dim)
    config_fields = dict(payload["config"]) if isinstance(payload["config"], dict) else {}
    if payload["format"] == LEGACY_FORMAT:
        config_fields["tokens"] = "paper"
    config_fields.setdefault("pool_halflife", 0.0)  # saved before recency pooling: the mean
    try:
        config = EncoderConfig(**config_fields)
    except (TypeError, ValueError) as error:
        raise EncoderCheckpointError(f"{path}: bad encoder config ({error})") from None
    env = payload.get("env")
    try:
        model = SafeTaskEncoder(config, obs_dim, act_dim, env=env if isinstance(env, str) else None)
    except ValueError as error:
        raise EncoderCheckpointError(f"{path}: {error}") from None
    recorded = payload.get("token_layout")
    if recorded is not None and recorded != model.layout.describe():
        ours = model.layout.describe()
        differs = ", ".join(f"{key} {recorded.get(key)!r} vs {ours[key]!r}" for key in ours
                            if not isinstance(recorded, dict) or recorded.get(key) != ours[key])
        raise EncoderCheckpointError(
            f"{path}: token layout differs from what this version derives ({differs}); retrain"
        )
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except (RuntimeError, TypeError, AttributeError) as error:
        first = str(error).strip().splitlines()
        reason = first[1].strip() if len(first) > 1 else (first[0] if first else "")
        raise EncoderCheckpointError(
            f"{path}: weights do not match the config ({reason[:160]})"
        ) from None
    model.hash = digest
    labels = payload.get("labels")
    old = payload["format"] == LEGACY_FORMAT  # trained before labels had a name: task ids
    model.labels = labels if isinstance(labels, str) else ("task" if old else None)
    model.metadata = {key: payload.get(key) for key in ("metrics", "store", "tasks", "versions")}
    return model.to(device).eval()
