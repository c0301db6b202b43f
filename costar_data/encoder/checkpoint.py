"""Encoder checkpoints: one ``torch.save`` file the online loop loads, checked on the way in.

The file holds a plain dict (loaded with ``weights_only=True``, so no code runs on load):
``format``, ``config`` (EncoderConfig fields), ``obs_dim``, ``act_dim``, ``state_dict`` (the
weights and the normalisation statistics ``feature_mean`` / ``feature_std``), ``metrics``,
``store`` (fingerprint of the data it was trained on), ``tasks`` (task ids), ``versions`` and
``content_sha256``. The last is a digest of everything else, checked on load: torch's zip reader
does not verify CRCs, so without it a flipped byte in the weights would load silently. The
file's own sha256 is the encoder hash that rollouts written by the online loop are tagged with.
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

FORMAT = "costar-encoder/1"
_KEYS = ("format", "config", "obs_dim", "act_dim", "state_dict", "metrics", "store", "tasks",
         "content_sha256")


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
) -> str:
    """Write ``model`` atomically (temp file + rename) and return the file's sha256."""
    path = Path(path)
    payload = {
        "format": FORMAT,
        "config": dataclasses.asdict(model.config),
        "obs_dim": model.obs_dim,
        "act_dim": model.act_dim,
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


def _read(path: Path) -> tuple[dict[str, Any], str]:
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
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise EncoderCheckpointError(f"{path}: not a {FORMAT} checkpoint (format {found!r})")
    missing = [key for key in _KEYS if key not in payload]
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
) -> SafeTaskEncoder:
    """Load an encoder for inference (eval mode) or finetuning.

    Args:
        path: checkpoint written by ``save_checkpoint`` / ``costar-pretrain-encoder``.
        expect_obs_dim, expect_act_dim: the env's sizes; a mismatch raises.
        device: where to put the model.

    Raises:
        EncoderCheckpointError: missing, damaged, foreign or mismatched checkpoint.
    """
    path = Path(path)
    payload, digest = _read(path)
    obs_dim = _check_dim(path, "obs_dim", payload["obs_dim"], expect_obs_dim)
    act_dim = _check_dim(path, "act_dim", payload["act_dim"], expect_act_dim)
    try:
        config = EncoderConfig(**payload["config"])
    except (TypeError, ValueError) as error:
        raise EncoderCheckpointError(f"{path}: bad encoder config ({error})") from None
    model = SafeTaskEncoder(config, obs_dim, act_dim)
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except (RuntimeError, TypeError, AttributeError) as error:
        first = str(error).strip().splitlines()
        reason = first[1].strip() if len(first) > 1 else (first[0] if first else "")
        raise EncoderCheckpointError(
            f"{path}: weights do not match the config ({reason[:160]})"
        ) from None
    model.hash = digest
    model.metadata = {key: payload.get(key) for key in ("metrics", "store", "tasks", "versions")}
    return model.to(device).eval()
