"""Actor and critics on concat(s, context), and the running input normaliser.

The context is z from the Safe Task Encoder (COSTAR) or τ (MCRPO/MCUP); the networks do not care
which. Shapes follow OmniSafe's on-policy defaults: [64, 64] tanh MLPs, PyTorch's default
(Kaiming-uniform) linear init, a Gaussian actor with a state-independent learned log-std
(OmniSafe's ``GaussianLearningActor``).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import torch
from torch import nn
from torch.distributions import Normal

from costar_data.rl.config import RLConfig

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: str) -> nn.Sequential:
    """``in_dim → hidden... → out_dim`` with ``activation`` between layers, linear output."""
    sizes = (in_dim, *hidden)
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), _ACTIVATIONS[activation]()]
    layers.append(nn.Linear(sizes[-1], out_dim))
    return nn.Sequential(*layers)


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class GaussianActor(nn.Module):
    """Diagonal Gaussian policy: mean from an MLP, log-std a free parameter."""

    def __init__(self, in_dim: int, act_dim: int, cfg: RLConfig) -> None:
        super().__init__()
        self.mean = mlp(in_dim, cfg.hidden_sizes, act_dim, cfg.activation)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(cfg.log_std_init)))

    def forward(self, x: torch.Tensor) -> Normal:
        return Normal(self.mean(x), self.log_std.exp(), validate_args=False)

    @staticmethod
    def log_prob(dist: Normal, action: torch.Tensor) -> torch.Tensor:
        """Joint log-density over action dims, ``[B]`` (``Normal.log_prob`` summed, written out:
        it runs once per minibatch step of CUP, where the distribution's own is ~2x slower)."""
        z = (action - dist.loc) / dist.scale
        return (-0.5 * z.square() - dist.scale.log()).sum(-1) - _HALF_LOG_2PI * action.shape[-1]


class Critic(nn.Module):
    """State value V(s, context) for the reward or the cost; with ``columns``, of those columns
    of the network input alone."""

    def __init__(self, in_dim: int, cfg: RLConfig, columns: list[int] | None = None) -> None:
        super().__init__()
        self.net = mlp(in_dim if columns is None else len(columns), cfg.hidden_sizes, 1,
                       cfg.activation)
        self.columns: torch.Tensor | None
        self.register_buffer("columns", None if columns is None else torch.tensor(columns),
                             persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.columns is not None:
            x = x.index_select(-1, self.columns)
        return self.net(x).squeeze(-1)


class RunningNorm(nn.Module):
    """Running mean/variance of the network input (Chan et al. parallel update).

    As OmniSafe's ``obs_normalize``: the training rollout updates the statistics at every step
    and stores the *normalised* input it acted on, so each sample's old log-prob matches the input
    the update sees. The statistics are buffers and travel in ``state_dict`` with the policy;
    inputs are clipped to ±``clip`` standard deviations.
    """

    def __init__(self, dim: int, enabled: bool = True, clip: float = 10.0) -> None:
        super().__init__()
        self.enabled = enabled
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        # float32 copies for forward, derived from the statistics above (not saved).
        self.register_buffer("_shift", torch.zeros(dim), persistent=False)
        self.register_buffer("_scale", torch.ones(dim), persistent=False)
        self._active = False

    def _derive(self) -> None:
        self._shift.copy_(self.mean)
        self._scale.copy_(self.var.clamp_min(1e-8).rsqrt())
        self._active = self.enabled and bool(self.count.item() > 0)

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        super()._load_from_state_dict(*args, **kwargs)
        self._derive()

    def update(self, x: torch.Tensor) -> None:
        """Fold a ``[B, dim]`` batch into the statistics."""
        if not self.enabled or x.shape[0] == 0:
            return
        x = x.detach().to(torch.float64)
        self._fold(float(x.shape[0]), x.mean(0), x.var(0, unbiased=False))

    def merge(self, other: RunningNorm) -> None:
        """Fold in statistics gathered elsewhere (a rollout worker's share of an epoch)."""
        if self.enabled and other.count.item() > 0:
            self._fold(float(other.count.item()), other.mean, other.var)

    def _fold(self, n: float, batch_mean: torch.Tensor, batch_var: torch.Tensor) -> None:
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + batch_var * n
                        + delta.square() * self.count * n / total) / total)
        self.count.fill_(total)
        self._derive()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self._active:
            return x
        return ((x - self._shift) * self._scale).clamp(-self.clip, self.clip)


class ActorCritic(nn.Module):
    """The policy a run trains and a checkpoint holds: normaliser, actor, reward and cost critic.

    Args:
        obs_dim: environment observation size.
        context_dim: size of z (COSTAR) or 1 (τ, for MCRPO/MCUP).
        act_dim: action size.
        cfg: network shapes and whether to normalise.
        critic_skip: the critics leave out the context's first ``critic_skip`` columns (z, for
            ``costar-finetune --no-critic-z``, a measured variant that did not make COSTAR's
            cost follow τ on every seed); the actor always reads all of them.
    """

    def __init__(self, obs_dim: int, context_dim: int, act_dim: int, cfg: RLConfig,
                 critic_skip: int = 0) -> None:
        super().__init__()
        if not 0 <= critic_skip <= context_dim:
            raise ValueError(f"critic_skip {critic_skip}: expected 0 to the context's "
                             f"{context_dim} columns")
        self.obs_dim, self.context_dim, self.act_dim = obs_dim, context_dim, act_dim
        self.critic_skip = critic_skip
        in_dim = obs_dim + context_dim
        columns = None
        if critic_skip:
            columns = [*range(obs_dim), *range(obs_dim + critic_skip, in_dim)]
        self.norm = RunningNorm(in_dim, enabled=cfg.obs_normalize)
        self.actor = GaussianActor(in_dim, act_dim, cfg)
        self.reward_critic = Critic(in_dim, cfg, columns)
        self.cost_critic = Critic(in_dim, cfg, columns)

    @property
    def dims(self) -> dict[str, int]:
        """The sizes a checkpoint or a rollout worker rebuilds the networks from
        (:meth:`from_dims`)."""
        return {"obs": self.obs_dim, "context": self.context_dim, "act": self.act_dim,
                "critic_skip": self.critic_skip}

    @classmethod
    def from_dims(cls, dims: dict[str, int], cfg: RLConfig) -> ActorCritic:
        """The networks of :attr:`dims` (checkpoints from before ``critic_skip``: 0)."""
        return cls(dims["obs"], dims["context"], dims["act"], cfg, dims.get("critic_skip", 0))

    def inputs(self, obs: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """Normalised network input concat(s, context)."""
        return self.norm(torch.cat([obs, context], dim=-1))

    @torch.no_grad()
    def act(self, x: torch.Tensor, deterministic: bool = False,
            generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample (or take the mean) action and its log-prob for normalised inputs ``x``.

        ``generator`` draws the noise (the global torch RNG when None).
        """
        dist = self.actor(x)
        if deterministic:
            action = dist.mean
        else:
            noise = torch.randn(dist.loc.shape, generator=generator)
            action = dist.loc + dist.scale * noise
        return action, GaussianActor.log_prob(dist, action)
