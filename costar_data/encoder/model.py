"""The Safe Task Encoder: a window of k transitions → task representation z = h + E2(c, τ).

Transformer path (the COSTAR paper): every transition (s, a, r, s', c, τ) is a token, embedded
linearly, plus a learned position; a pre-norm ``nn.TransformerEncoder`` mixes the tokens and a
masked mean over the valid ones gives h. The safe residual block E2 is an MLP over the window's
safety part {c_i, τ_i} and its mask, so cost events and their timing reach z directly. Ablations:
``arch="mlp"`` replaces the transformer by an MLP over the flattened masked window, and
``residual=False`` drops E2.

Callers hand ``encode`` raw transitions; the encoder derives its token features itself
(``tokens.py``, ``config.tokens``), so the online loop, evaluation and users never build them.

Windows may be partly padded (the first steps of an episode): ``mask[b, i]`` is True for a real
transition. Padded tokens are zeroed, excluded from attention and pooling, and a window with no
real transition at all encodes to a finite z. Windows are left-padded, so the last token is the
newest; pooling weights halve every ``config.pool_halflife`` steps back from it (8 by default;
0 is the plain mean), so z follows a constraint switch sooner
(benchmarks/results/conditioning-pool.md).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping

import torch
from torch import nn

from costar_data.encoder.config import EncoderConfig
from costar_data.encoder.features import SAFETY_COLUMNS, Normaliser, normalise, token_matrix
from costar_data.encoder.tokens import TokenLayout

# (masked tokens [B, k, F], mask [B, k]) → h [B, z_dim]
Trunk = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(n_in, n_out))
        if i < len(sizes) - 2:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


class _TransformerTrunk(nn.Module):
    """Tokens → h: linear embedding, learned positions, pre-norm transformer, masked
    (recency-weighted) mean."""

    def __init__(self, config: EncoderConfig, features: int) -> None:
        super().__init__()
        self.embed = nn.Linear(features, config.width)
        self.position = nn.Parameter(torch.randn(config.window, config.width) * 0.02)
        layer = nn.TransformerEncoderLayer(
            config.width, config.heads, config.ff_width, config.dropout,
            activation="gelu", batch_first=True, norm_first=True,
        )
        self.body = nn.TransformerEncoder(
            layer, config.layers, norm=nn.LayerNorm(config.width), enable_nested_tensor=False
        )
        self.head = nn.Linear(config.width, config.z_dim)
        age = torch.arange(config.window - 1, -1, -1, dtype=torch.float32)
        pool = (torch.exp2(-age / config.pool_halflife) if config.pool_halflife > 0
                else torch.ones(config.window))
        self.register_buffer("pool", pool, persistent=False)  # derived from the config

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        # An all-padding window would give attention no key at all (NaN); let it attend to its
        # zeroed tokens instead and pool to zero below.
        empty = ~mask.any(dim=1, keepdim=True)
        tokens = self.body(self.embed(x) + self.position, src_key_padding_mask=~(mask | empty))
        return self.head(_masked_mean(tokens, mask, self.pool))

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """Tokens ``[..., F]`` → their embedding without its bias ``[..., width]``: a linear map
        of each token alone, so a rolling window computes it once per transition, and a zero
        (padded) token stays zero."""
        return nn.functional.linear(x, self.embed.weight)

    def infer(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``forward``'s function for inference (no dropout), with the layers' own weights, of
        ``project``ed tokens (the first ``width`` columns of ``x``; any after them are ignored).

        The online loop encodes every step, so this skips what ``nn.TransformerEncoder`` adds
        to a small call on CPU: per-call checks, the padding mask's conversion to a float mask
        (no mask at all when every window is fully real), copies, and, with its fused fast
        path, a slow masked softmax (benchmarks/results/encoder-call.md).
        """
        batch, k = mask.shape
        keep = mask | ~mask.any(dim=1, keepdim=True)  # as forward: an empty window sees itself
        attend = None if bool(keep.all()) else keep.view(batch, 1, 1, k)
        h = x[..., : self.position.shape[1]] + (self.embed.bias + self.position)
        for layer in self.body.layers:
            h = _attention(layer.self_attn, layer.norm1(h), attend).add_(h)
            h = layer.linear2(layer.activation(layer.linear1(layer.norm2(h)))).add_(h)
        return self.head(_masked_mean(self.body.norm(h), mask, self.pool))


def _attention(
    attn: nn.MultiheadAttention, x: torch.Tensor, attend: torch.Tensor | None
) -> torch.Tensor:
    """``attn(x, x, x)``'s output for batch-first ``x`` [B, k, width], keys where ``attend``."""
    batch, k, width = x.shape
    heads = attn.num_heads
    qkv = nn.functional.linear(x, attn.in_proj_weight, attn.in_proj_bias)
    q, key, v = qkv.view(batch, k, 3, heads, width // heads).permute(2, 0, 3, 1, 4).unbind(0)
    out = nn.functional.scaled_dot_product_attention(q, key, v, attn_mask=attend)
    return attn.out_proj(out.transpose(1, 2).reshape(batch, k, width))


def _masked_mean(tokens: torch.Tensor, mask: torch.Tensor, pool: torch.Tensor) -> torch.Tensor:
    """Mean of ``tokens`` [B, k, width] over the real ones, weighted by ``pool`` [k]; zero for
    a window with none."""
    weights = (mask.to(tokens.dtype) * pool).unsqueeze(-1)
    return (tokens * weights).sum(dim=1) / weights.sum(dim=1).clamp(min=1e-12)


class _MLPTrunk(nn.Module):
    """Ablation trunk: an MLP over the flattened, masked window and its mask."""

    def __init__(self, config: EncoderConfig, features: int) -> None:
        super().__init__()
        size_in = config.window * (features + 1)
        self.net = _mlp([size_in, config.mlp_hidden, config.mlp_hidden, config.z_dim])

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        flat = torch.cat([x, mask.unsqueeze(-1).to(x.dtype)], dim=-1)
        return self.net(flat.flatten(1))


class SafeTaskEncoder(nn.Module):
    """Encodes windows of k transitions into z; carries its normalisation statistics.

    Args:
        config: architecture.
        obs_dim: observation size of the env the encoder is for.
        act_dim: action size.
        normaliser: statistics of derived tokens from the training store (identity when None).
        env: the env the encoder is for (inferred from ``obs_dim`` when None); the ``invariant``
            token layout reads that env's observation indices.

    ``forward`` takes *derived, normalised* tokens (what the window sampler produces);
    ``encode`` takes raw fields or raw tokens, derives the features and normalises them itself.
    ``hash`` is the sha256 of the checkpoint the model was loaded from (None for a model that
    was not loaded), ``labels`` the contrastive labels it was trained with (None when unknown)
    and ``metadata`` that checkpoint's metrics, store fingerprint, task ids and versions.
    """

    def __init__(
        self,
        config: EncoderConfig,
        obs_dim: int,
        act_dim: int,
        normaliser: Normaliser | None = None,
        env: str | None = None,
    ) -> None:
        super().__init__()
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(
                f"encoder dims: expected obs_dim, act_dim >= 1, got {obs_dim}, {act_dim}"
            )
        self.config = config
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.layout = TokenLayout.build(config.tokens, env, obs_dim, act_dim)
        self.env = self.layout.env
        self.raw_features = self.layout.raw_dim
        self.features = self.layout.dim
        self.hash: str | None = None
        self.labels: str | None = None
        self.metadata: dict[str, object] = {}
        stats = normaliser or Normaliser.identity(self.features, config.tokens)
        if stats.mean.shape != (self.features,) or stats.std.shape != (self.features,):
            raise ValueError(
                f"normaliser: expected statistics of {self.features} features, "
                f"got {stats.mean.shape[0]}"
            )
        if stats.tokens is not None and stats.tokens != config.tokens:
            raise ValueError(f"normaliser: statistics of {stats.tokens!r} tokens, the encoder "
                             f"derives {config.tokens!r} tokens")
        self.register_buffer("feature_mean", torch.as_tensor(stats.mean, dtype=torch.float32))
        self.register_buffer("feature_std", torch.as_tensor(stats.std, dtype=torch.float32))
        trunk = _TransformerTrunk if config.arch == "transformer" else _MLPTrunk
        self.trunk = trunk(config, self.features)
        self.residual = (
            _mlp([3 * config.window, config.residual_hidden, config.residual_hidden, config.z_dim])
            if config.residual else None
        )

    @property
    def normaliser(self) -> Normaliser:
        """The token statistics the encoder was trained with (and the layout they are of)."""
        return Normaliser(self.feature_mean.cpu().numpy(), self.feature_std.cpu().numpy(),
                          self.config.tokens)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Normalised tokens ``[..., k, F]`` and mask ``[..., k]`` → z ``[..., z_dim]``."""
        return self._z(x, mask, self.trunk)

    def _z(self, x: torch.Tensor, mask: torch.Tensor, trunk: Trunk) -> torch.Tensor:
        """z with ``trunk`` computing h: the module's ``forward`` or its inference twin."""
        lead = x.shape[:-2]
        x = x.reshape(-1, *x.shape[-2:])
        mask = mask.reshape(-1, mask.shape[-1]).bool()
        x = x * mask.unsqueeze(-1).to(x.dtype)
        z = trunk(x, mask)
        if self.residual is not None:
            safety = torch.cat([x[..., SAFETY_COLUMNS], mask.unsqueeze(-1).to(x.dtype)], dim=-1)
            z = z + self.residual(safety.flatten(1))
        return z.reshape(*lead, -1)

    def encode(
        self,
        windows: Mapping[str, object] | torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Raw windows → z ``[B, z_dim]``, in eval mode and without gradients (for a policy).

        Args:
            windows: a dict of ``[B, L, ...]`` fields obs, action, reward, next_obs, cost,
                threshold (numpy or torch), or raw tokens ``[B, L, F]`` in ``features.py``'s
                column order (never derived features: the encoder derives them). ``L <= k``;
                shorter windows are left-padded to k, as at the start of an episode.
            mask: ``[B, L]`` bool, True for real transitions; all True when None.
        """
        device = self.feature_mean.device
        if isinstance(windows, torch.Tensor):
            tokens = windows.to(device=device, dtype=torch.float32)
            if tokens.ndim != 3 or tokens.shape[-1] != self.raw_features:
                raise ValueError(
                    f"windows: expected raw tokens [B, L, {self.raw_features}] for obs_dim "
                    f"{self.obs_dim}, act_dim {self.act_dim}, got {tuple(tokens.shape)}"
                )
        else:
            tokens = token_matrix(windows, self.obs_dim, self.act_dim).to(device)
            if tokens.ndim != 3:
                raise ValueError(
                    f"windows: expected fields shaped [B, L, ...], got {tuple(tokens.shape)}"
                )
        batch, length = tokens.shape[:2]
        k = self.config.window
        if length > k:
            raise ValueError(f"windows: {length} steps per window, the encoder takes at most k={k}")
        if mask is None:
            mask = torch.ones(batch, length, dtype=torch.bool, device=device)
        mask = torch.as_tensor(mask, device=device).bool()
        if mask.shape != (batch, length):
            raise ValueError(f"mask: expected shape {(batch, length)}, got {tuple(mask.shape)}")
        tokens = self.prepare(tokens)
        if length < k:
            tokens = nn.functional.pad(tokens, (0, 0, k - length, 0))
            mask = nn.functional.pad(mask, (k - length, 0))
        return self.encode_prepared(tokens, mask)

    @torch.no_grad()
    def prepare(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw tokens ``[..., raw_features]`` → what ``encode_prepared`` reads of each token
        (without gradients: it is the inference path's).

        Token by token (no token's features depend on another's), so a rolling window can
        prepare each transition once when it arrives: the online loop's ``WindowContext`` does,
        instead of deriving, normalising and embedding all k tokens of every window at every
        step. A zero prepared token is a padded one.
        """
        return self.project(normalise(self.layout.derive(raw), self.feature_mean,
                                      self.feature_std))

    def project(self, tokens: torch.Tensor) -> torch.Tensor:
        """Normalised derived tokens ``[..., F]`` (what ``forward`` reads) → prepared tokens.

        For the transformer, each token's embedding without its bias followed by its safety
        columns (for the residual block E2): ``width + 2`` columns, however wide the token
        features are. The MLP ablation mixes the whole flattened window, so it keeps the tokens.
        """
        if not isinstance(self.trunk, _TransformerTrunk):
            return tokens
        return torch.cat([self.trunk.project(tokens), tokens[..., SAFETY_COLUMNS]], dim=-1)

    def encode_prepared(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """z of windows of ``prepare``d tokens ``[B, k, ·]`` with mask ``[B, k]`` (what ``encode``
        ends with), in eval mode and without gradients; the transformer runs ``infer``."""
        trunk = self.trunk.infer if isinstance(self.trunk, _TransformerTrunk) else self.trunk
        training = self.training  # finetuning leaves the model in train mode; z must not drop out
        self.eval()
        try:
            with torch.no_grad():
                return self._z(tokens, mask, trunk)
        finally:
            self.train(training)
