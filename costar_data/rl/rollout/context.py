"""Online context for the policy: z from each env's current episode, or the task's τ.

``WindowContext`` (COSTAR) keeps, for each env of a vector env, a rolling window of its current
episode's last k transitions (s, a, r, s', c, τ), left-padded and masked at the episode start
exactly as the encoder's ``encode`` pads short windows, and cleared when the episode ends. Each
transition is handed to the encoder raw once, when it arrives (``encoder.prepare`` derives and
normalises its token features), and the window keeps the prepared tokens, so a step prepares N
tokens instead of N·k; all envs' windows then go through the encoder in one batched call
(``encode_prepared``). The z equals ``encoder.encode`` of the explicit raw window.
``ThresholdContext`` (MCRPO/MCUP) is the same interface over τ alone.

The loop drives either one the same way, per step::

    ctx = context.value()                 # [N, dim] for the action
    ... step the envs ...
    context.observe(obs, action, reward, next_obs, cost, threshold)
    next_ctx = context.value()            # context of s' (bootstraps truncated episodes)
    context.end_episodes(done, new_threshold)
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from costar_data.encoder.features import token_dim, token_matrix


class _EncoderConfig(Protocol):
    window: int
    z_dim: int


class Encoder(Protocol):
    """What the online loop needs of a Safe Task Encoder (``costar_data.encoder.load``)."""

    config: _EncoderConfig
    obs_dim: int
    act_dim: int

    def prepare(self, raw: torch.Tensor) -> torch.Tensor: ...

    def encode_prepared(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor: ...


class ThresholdContext:
    """Context = the current task's τ, one number per env (the MCRPO/MCUP baselines)."""

    dim = 1

    def __init__(self, num_envs: int) -> None:
        self._tau = torch.zeros(num_envs, 1)

    def begin(self, thresholds: np.ndarray) -> None:
        """All envs start an episode with these τ."""
        self._tau[:, 0] = torch.as_tensor(np.asarray(thresholds, np.float32))

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        """τ does not change within an episode; nothing to record."""

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        """Envs in ``done`` start a new episode with ``thresholds[done]``."""
        done = torch.as_tensor(np.asarray(done, bool))
        self._tau[done, 0] = torch.as_tensor(np.asarray(thresholds, np.float32))[done]

    def value(self) -> torch.Tensor:
        return self._tau.clone()

    def refresh(self) -> None:
        """Nothing depends on trained weights."""


class WindowContext:
    """Context = z of each env's last k transitions of its current episode (COSTAR).

    Args:
        num_envs: N, envs of the vector env.
        encoder: the Safe Task Encoder (frozen or being finetuned; call ``refresh`` after its
            weights change).
        mha_fastpath: let PyTorch use its fused inference path for the encoder's transformer
            layers. Off by default: with a key-padding mask that path spends ~40 % of the call in
            ``_masked_softmax`` on CPU, and the plain path is ~1.5x faster here
            (``benchmarks/results/loop.md``); both compute the same z.
    """

    def __init__(self, num_envs: int, encoder: Encoder, mha_fastpath: bool = False) -> None:
        self.encoder = encoder
        self.mha_fastpath = mha_fastpath
        self.k = int(encoder.config.window)
        self.dim = int(encoder.config.z_dim)
        self.obs_dim, self.act_dim = int(encoder.obs_dim), int(encoder.act_dim)
        width = encoder.prepare(torch.zeros(1, token_dim(self.obs_dim, self.act_dim))).shape[-1]
        # prepared tokens (derived and normalised by the encoder, one transition at a time)
        self.tokens = np.zeros((num_envs, self.k, width), np.float32)
        self.mask = np.zeros((num_envs, self.k), bool)
        self.calls = 0  # encoder calls so far (one per step, plus one per refresh)
        self._empty_z = self._encode_empty()
        self._z = self._empty_z.expand(num_envs, -1).clone()

    def _call(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        previous = torch.backends.mha.get_fastpath_enabled()
        torch.backends.mha.set_fastpath_enabled(self.mha_fastpath)
        try:
            return self.encoder.encode_prepared(tokens, mask)
        finally:
            torch.backends.mha.set_fastpath_enabled(previous)

    def _encode_empty(self) -> torch.Tensor:
        """z of an episode's first step: a window with no real transition (same for all envs)."""
        tokens = torch.zeros(1, self.k, self.tokens.shape[-1])
        return self._call(tokens, torch.zeros(1, self.k, dtype=torch.bool))[0]

    def _encode(self) -> torch.Tensor:
        self.calls += 1
        return self._call(torch.from_numpy(self.tokens), torch.from_numpy(self.mask))

    def begin(self, thresholds: np.ndarray) -> None:
        """All envs start an episode: empty windows."""
        self.tokens[:] = 0.0
        self.mask[:] = False
        self._z = self._empty_z.expand(self.tokens.shape[0], -1).clone()

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        """Append one transition per env (``[N, ...]`` arrays) and re-encode every window; only
        the new transition is prepared (``encoder.prepare``), the window's others were when they
        arrived."""
        row = token_matrix({"obs": obs, "action": action, "reward": reward,
                            "next_obs": next_obs, "cost": cost, "threshold": threshold},
                           self.obs_dim, self.act_dim, source="online context")
        self.tokens[:, :-1] = self.tokens[:, 1:]
        self.mask[:, :-1] = self.mask[:, 1:]
        self.tokens[:, -1] = self.encoder.prepare(row).numpy()
        self.mask[:, -1] = True
        self._z = self._encode()

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        """Clear the windows of envs whose episode ended; their next z is the empty-window z."""
        done = np.asarray(done, bool)
        if done.any():
            self.tokens[done] = 0.0
            self.mask[done] = False
            self._z[torch.from_numpy(done)] = self._empty_z

    def value(self) -> torch.Tensor:
        return self._z.clone()

    def refresh(self) -> None:
        """Re-encode after the encoder's weights changed (finetune mode, each epoch). Prepared
        tokens stay valid: finetuning keeps the encoder's token statistics (its normaliser)."""
        self._empty_z = self._encode_empty()
        self._z = self._encode()
        empty = torch.from_numpy(~self.mask.any(axis=1))
        self._z[empty] = self._empty_z
