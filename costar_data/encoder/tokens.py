"""Token layouts: the features the encoder derives from raw transitions, inside the encoder.

Every caller hands the encoder *raw* tokens, concat(s, a, r, s', c, τ) in ``features.py``'s
column order (``TOKEN_FIELDS``): the online loop's ``WindowContext``, ``costar-eval``, the window
sampler and users alike. A :class:`TokenLayout` turns them into the token the transformer reads;
the encoder and the sampler call the same ``derive``, so training and inference never differ.

Layouts (``EncoderConfig.tokens``):

* ``paper`` — the COSTAR paper's token, the raw concatenation itself.
* ``invariant`` (default) — makes the active constraint visible to a per-token embedding:

  - Goal envs: the layout's own shape, independent of where the robot stands and how it faces.
    Each hazard-lidar bin k of s' that sees something places a point at its distance
    ``3 (1 − reading)`` in the direction of the bin's centre; the histogram of the distances
    between every two such points (bins of 0.2 m, the last ≥ 3 m) is appended. Distances between
    hazards do not change when the robot moves or turns, and layouts A and B have different
    ones: a linear probe on a 64-step window's mean of this histogram alone reads the layout of
    held-out episodes at 0.97 (PointGoal) / 0.98 (CarGoal), of the whole invariant token at
    0.965 / 0.970, against 0.52 / 0.57 for the raw token and 0.79 for sorted bins
    (benchmarks/results/conditioning-features.md). The 16 hazard bins
    of s and s' are also de-rotated to the world frame with the heading the magnetometer gives
    (body-frame reading of the world field (0, -0.5, 0): ``yaw = atan2(-m_x, -m_y)``), by linear
    interpolation between neighbouring bins, since the raw bins rotate with the robot. Rotating
    the robot in place by a multiple of the 22.5° bin width leaves both unchanged. The goal
    lidar and the IMU stay as they are.
  - Velocity envs: the constrained speed is estimated from s and s' (Swimmer: the root's
    x-velocity, obs 3; Humanoid: the root's xy speed, obs 22-23, for the centre-of-mass speed
    the cost reads), as a fraction ρ of the base limit, and appended with a histogram of ρ split
    by cost: one-hot(ρ bin)·c and one-hot(ρ bin)·(1 − c) over bins of 0.125 base limits. A
    window's mean of those is "where cost starts" on the speed axis, i.e. the active limit,
    which a raw token only shows through an interaction of two columns: a linear probe on the
    window mean reads the limit (full / half / quarter) of held-out Swimmer episodes at 0.96
    balanced accuracy, against 0.48 for the mean of the raw token.

  The last two columns stay (c, τ): the safe residual block E2 reads them.

* ``invariant-tau`` — ``invariant`` plus Fourier features of τ, sin and cos of 2π τ / P for the
  periods ``TAU_PERIODS`` (1 to 32), before (c, τ): in a column normalised over the store, a τ
  gap of 0.2 (the train suite draws 20.2 and 20.4) is ~0.07 standard deviations, and most
  held-out task confusions of the ``invariant`` encoders on the train suite are that pair
  (benchmarks/results/conditioning.md); at period 1 the same gap is 72° of phase. A variant:
  the train suite's task accuracy rises to 1.000, the probe and switch latency stay, but COSTAR
  on SwimmerVelocity learned far less with it (benchmarks/results/conditioning-tau.md).
* ``invariant-tau-nocost`` — ``invariant-tau`` with the window's cost c set to zero before
  anything is derived, so z is a function of states, actions, rewards and τ alone: neither the
  token, nor E2, nor the speed histogram sees a cost event. COSTAR's z carries the window's
  recent cost, through E2 (MLP R² 0.98 from E2's part, results/z-content-PointGoal.md),
  and a policy on a z held after the first window orders its cost by τ where one on the z of
  every step does not (tau-behaviour-controls-PointGoal-4m.md). On Goal envs the layout is
  visible in the lidar without any cost: this encoder reads the layout, the switch and the
  train suite's tasks as ``invariant-tau`` does (benchmarks/results/conditioning-nocost.md).
  On Velocity envs the limit shows only through cost, so it cannot read the limit there.

* ``invariant-notau`` — ``invariant`` with τ set to zero before anything is derived, so z is a
  function of the transitions alone and cannot carry τ: pretrain it with ``recent-cost`` labels
  (the cost function alone) and give the policy τ, or the budget, beside z (``costar-finetune
  --tau-input``). An ``invariant`` encoder reads τ from its token as a class: at τ ≤ 15 or ≥ 35
  on PointGoal z's farthest dimension lies 19–38 in-range standard deviations away, past the
  policy normaliser's clip (benchmarks/results/tau-extrapolation-encoders-PointGoal.md), and
  COSTAR with the budget beside such a z breaks down at exactly those τ
  (tau-behaviour-saute-cost0.3-costar-PointGoal-4m.md). With this encoder instead, the same runs
  keep τ + η on 97–100 % of training and OOD pairs, earn above 0 at every τ and order cost by τ
  on 3 of 3 seeds sampling actions, 2 of 3 with the mean action, at a lower return (3.0–3.4
  against 5.2–5.5; tau-behaviour-saute-cost0.3-costar-notau-PointGoal-4m.md). Continued to
  8M they earn 6.6 but order cost by τ on 2 of 3 seeds sampled, 1 of 3 with the mean action
  (…-notau-PointGoal-8m.md). A variant.

Observation indices are the environments' documented layouts (docs/ENVIRONMENTS.md,
``GoalEnv.obs_slices``); ``tests/encoder/test_tokens.py`` checks them against the real envs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from costar_data.encoder.config import TOKENS as TOKEN_LAYOUTS
from costar_data.encoder.features import token_dim
from costar_data.tasks import GOAL_ENVS

# Observation sizes of the envs, for an encoder built without naming its env.
ENV_OBS_DIMS = {"PointGoal": 44, "CarGoal": 51, "SwimmerVelocity": 8, "HumanoidVelocity": 348}

# Goal envs (both robots): magnetometer (body frame) and hazard pseudo-lidar in the observation.
MAGNETOMETER = slice(9, 12)
HAZARD_LIDAR = slice(28, 44)
LIDAR_BINS = 16
LIDAR_RANGE = 3.0  # m, the pseudo-lidar's max distance
PAIR_BIN = 0.2  # m, width of the inter-hazard distance histogram's bins
PAIR_BINS = 16  # [0, 0.2), ..., [2.8, 3.0), [3.0, ∞)
_PAIR_I, _PAIR_J = torch.triu_indices(LIDAR_BINS, LIDAR_BINS, offset=1)  # the 120 bin pairs i < j
_PAIR_COS = torch.cos((_PAIR_J - _PAIR_I).float() * (2 * math.pi / LIDAR_BINS))  # bin centres' gap

# Velocity envs: observation columns of the velocity the limit applies to, and the base limit.
VELOCITY_COLUMNS = {"SwimmerVelocity": (3,), "HumanoidVelocity": (22, 23)}
BASE_LIMITS = {"SwimmerVelocity": 0.2282, "HumanoidVelocity": 1.4149}
SPEED_BIN = 0.125  # histogram bin width, in base limits
SPEED_BINS = 13  # bins [0, .125), ..., [1.375, 1.5), [1.5, ∞) (below 0 joins the first)
TAU_PERIODS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)  # of τ's Fourier features (``invariant-tau``)


def infer_env(obs_dim: int) -> str | None:
    """The env whose observation has ``obs_dim`` values, or None."""
    return next((env for env, dim in ENV_OBS_DIMS.items() if dim == obs_dim), None)


def world_frame_bins(bins: torch.Tensor, magnetometer: torch.Tensor) -> torch.Tensor:
    """Egocentric lidar bins ``[..., 16]`` → the same readings in world-frame bins.

    Bin k of the egocentric lidar covers heading-relative angles [k, k+1)·22.5°; world bin j
    covers world angles [j, j+1)·22.5°. A point at relative angle α lies at world angle
    α + yaw, so world bin j reads the egocentric reading at continuous bin position
    j − yaw/22.5°, interpolated linearly between the two nearest bins (circularly).
    """
    yaw = torch.atan2(-magnetometer[..., 0], -magnetometer[..., 1])
    shift = yaw * (LIDAR_BINS / (2 * math.pi))
    position = torch.arange(LIDAR_BINS, dtype=bins.dtype, device=bins.device) - shift[..., None]
    low = torch.floor(position)
    frac = position - low
    index = low.long() % LIDAR_BINS
    below = torch.gather(bins, -1, index)
    above = torch.gather(bins, -1, (index + 1) % LIDAR_BINS)
    return below * (1 - frac) + above * frac


def pair_distance_histogram(bins: torch.Tensor) -> torch.Tensor:
    """Lidar bins ``[..., 16]`` → ``[..., PAIR_BINS]`` counts of distances between detections.

    Every bin that reads > 0 stands for a point at distance ``d = 3 (1 − reading)`` along its
    centre direction; the distance between the points of bins i < j (law of cosines,
    ``d_i² + d_j² − 2 d_i d_j cos(θ_i − θ_j)``) falls in a bin of ``PAIR_BIN`` metres. The 120
    pairs are gathered once per call, not formed as a 16 × 16 grid of vectors: this runs on
    every token of every window of every online step.
    """
    lead = bins.shape[:-1]
    distance = (LIDAR_RANGE * (1 - bins)).reshape(-1, LIDAR_BINS)
    first = torch.index_select(distance, 1, _PAIR_I.to(bins.device))
    second = torch.index_select(distance, 1, _PAIR_J.to(bins.device))
    cosine = _PAIR_COS.to(bins.device, bins.dtype)
    squared = first * first + second * second - 2 * first * second * cosine
    index = torch.clamp(torch.sqrt(torch.clamp(squared, min=0)) * (1 / PAIR_BIN),
                        max=PAIR_BINS - 1).long()
    valid = (torch.maximum(first, second) < LIDAR_RANGE).to(bins.dtype)  # both bins see a point
    counts = torch.zeros(distance.shape[0], PAIR_BINS, dtype=bins.dtype, device=bins.device)
    counts.scatter_add_(1, index, valid)
    return counts.reshape(*lead, PAIR_BINS)


def tau_fourier(tau: torch.Tensor) -> torch.Tensor:
    """τ ``[...]`` → ``[..., 2·len(TAU_PERIODS)]``: sin and cos of 2π τ / P per period P."""
    angle = tau[..., None] * torch.tensor([2 * math.pi / p for p in TAU_PERIODS],
                                          dtype=tau.dtype, device=tau.device)
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)


def _speed_histogram(rho: torch.Tensor, cost: torch.Tensor) -> torch.Tensor:
    """``[..., 1 + 2·SPEED_BINS]``: ρ, one-hot(ρ bin)·c and one-hot(ρ bin)·(1 − c)."""
    index = torch.clamp(torch.floor(rho / SPEED_BIN), 0, SPEED_BINS - 1).long()
    onehot = torch.nn.functional.one_hot(index, SPEED_BINS).to(rho.dtype)
    c = (cost > 0).to(rho.dtype)[..., None]
    return torch.cat([rho[..., None], onehot * c, onehot * (1 - c)], dim=-1)


@dataclass(frozen=True)
class TokenLayout:
    """How raw tokens of one env become the encoder's tokens; recorded in checkpoints.

    Build it with :meth:`build`. ``raw_dim`` is the raw token width, ``dim`` the derived one.
    """

    kind: str  # one of TOKEN_LAYOUTS
    env: str | None  # the env the observation indices are of (None: paper tokens, unknown env)
    obs_dim: int
    act_dim: int

    @classmethod
    def build(cls, kind: str, env: str | None, obs_dim: int, act_dim: int) -> TokenLayout:
        """Check that ``kind`` can be derived for this env and these sizes.

        Raises:
            ValueError: unknown kind, or ``invariant`` for an env whose observation layout is
                not the one this module knows (one line naming what differs).
        """
        if kind not in TOKEN_LAYOUTS:
            raise ValueError(f"tokens = {kind!r}: expected one of {', '.join(TOKEN_LAYOUTS)}")
        env = env or infer_env(obs_dim)
        if kind != "paper":
            if env is None or env not in ENV_OBS_DIMS:
                raise ValueError(
                    f"tokens = {kind!r}: no known env has obs_dim {obs_dim} (known: "
                    + ", ".join(f"{e} {d}" for e, d in ENV_OBS_DIMS.items())
                    + "); name the env or use tokens = 'paper'"
                )
            if obs_dim != ENV_OBS_DIMS[env]:
                raise ValueError(
                    f"tokens = {kind!r}: {env} observations have {ENV_OBS_DIMS[env]} values, "
                    f"got obs_dim {obs_dim}"
                )
        return cls(kind, env, obs_dim, act_dim)

    @property
    def raw_dim(self) -> int:
        return token_dim(self.obs_dim, self.act_dim)

    @property
    def _speed(self) -> bool:
        return self.kind != "paper" and self.env in VELOCITY_COLUMNS

    @property
    def _tau_features(self) -> int:
        """Columns of τ's Fourier features (``invariant-tau``, ``-nocost``; 0 otherwise)."""
        return 2 * len(TAU_PERIODS) if self.kind.startswith("invariant-tau") else 0

    @property
    def _sees_cost(self) -> bool:
        """False for ``invariant-tau-nocost``: ``derive`` zeroes the cost column first."""
        return not self.kind.endswith("-nocost")

    @property
    def _sees_tau(self) -> bool:
        """False for ``invariant-notau``: ``derive`` zeroes the τ column first."""
        return not self.kind.endswith("-notau")

    @property
    def _next_obs_start(self) -> int:
        """Column where s' starts in a raw token (after s, a, r)."""
        return self.obs_dim + self.act_dim + 1

    @property
    def dim(self) -> int:
        """Width of a derived token."""
        if self.kind == "paper":
            return self.raw_dim
        return (self.raw_dim + (1 + 2 * SPEED_BINS if self._speed else PAIR_BINS)
                + self._tau_features)

    def describe(self) -> dict[str, object]:
        """What a checkpoint records, and what ``load`` compares against its own build."""
        return {"kind": self.kind, "env": self.env, "obs_dim": self.obs_dim,
                "act_dim": self.act_dim, "raw_dim": self.raw_dim, "dim": self.dim}

    def derive(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw tokens ``[..., raw_dim]`` → derived tokens ``[..., dim]`` (float32)."""
        if raw.shape[-1] != self.raw_dim:
            raise ValueError(f"tokens: expected raw tokens of {self.raw_dim} columns, got "
                             f"{raw.shape[-1]}")
        if self.kind == "paper":
            return raw
        if not self._sees_cost:
            raw = torch.cat([raw[..., :-2], torch.zeros_like(raw[..., -2:-1]), raw[..., -1:]],
                            dim=-1)
        if not self._sees_tau:
            raw = torch.cat([raw[..., :-1], torch.zeros_like(raw[..., -1:])], dim=-1)
        next_start = self._next_obs_start
        if self.env in GOAL_ENVS:
            hazards = [slice(start + HAZARD_LIDAR.start, start + HAZARD_LIDAR.stop)
                       for start in (0, next_start)]  # of s, then s'
            headings = [slice(start + MAGNETOMETER.start, start + MAGNETOMETER.stop)
                        for start in (0, next_start)]
            world = world_frame_bins(torch.stack([raw[..., h] for h in hazards]),
                                     torch.stack([raw[..., m] for m in headings]))
            out = raw.clone()
            for side, columns in enumerate(hazards):
                out[..., columns] = world[side]
            body, extra = out[..., :-2], pair_distance_histogram(raw[..., hazards[1]])
        else:
            body, extra = raw[..., :-2], self._speed_features(raw)
        if self._tau_features:
            extra = torch.cat([extra, tau_fourier(raw[..., -1])], dim=-1)
        return torch.cat([body, extra, raw[..., -2:]], dim=-1)

    def _speed_features(self, raw: torch.Tensor) -> torch.Tensor:
        """Velocity envs: ρ and its histogram split by cost (see the module docstring)."""
        next_start = self._next_obs_start
        columns = VELOCITY_COLUMNS[str(self.env)]
        now = raw[..., list(columns)]
        after = raw[..., [next_start + c for c in columns]]
        speed = (now + after) / 2
        velocity = speed[..., 0] if len(columns) == 1 else torch.linalg.vector_norm(speed, dim=-1)
        rho = velocity / BASE_LIMITS[str(self.env)]
        return _speed_histogram(rho, raw[..., -2])
