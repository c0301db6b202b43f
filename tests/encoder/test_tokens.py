"""Token layouts on real MuJoCo envs: the invariant features mean what tokens.py says."""

import math

import gymnasium
import numpy as np
import pytest
import torch

from costar_data.encoder import EncoderConfig, SafeTaskEncoder
from costar_data.encoder.features import normalise, token_dim, token_matrix
from costar_data.encoder.tokens import (
    BASE_LIMITS,
    ENV_OBS_DIMS,
    HAZARD_LIDAR,
    MAGNETOMETER,
    PAIR_BINS,
    TAU_PERIODS,
    TokenLayout,
    tau_fourier,
)

BIN = 2 * math.pi / 16


def _token(obs: np.ndarray, next_obs: np.ndarray, cost: float = 0.0) -> dict[str, np.ndarray]:
    """Fields of transitions ``obs [n, o] → next_obs`` (one transition for 1-D arrays)."""
    obs, next_obs = np.atleast_2d(obs), np.atleast_2d(next_obs)
    n = len(obs)
    return {"obs": obs, "action": np.zeros((n, 2), np.float32), "reward": np.zeros(n),
            "next_obs": next_obs, "cost": np.full(n, cost), "threshold": np.full(n, 25.0)}


def _hazard_columns(layout: TokenLayout) -> list[int]:
    """The hazard lidar's bins of s and s' (world frame once derived)."""
    o, a = layout.obs_dim, layout.act_dim
    return [*range(HAZARD_LIDAR.start, HAZARD_LIDAR.stop),
            *range(o + a + 1 + HAZARD_LIDAR.start, o + a + 1 + HAZARD_LIDAR.stop)]


def _pair_columns(layout: TokenLayout) -> list[int]:
    """The inter-hazard distance histogram the invariant layout appends."""
    return list(range(layout.raw_dim - 2, layout.raw_dim - 2 + PAIR_BINS))


def _pose_obs(env, x: float, y: float, yaw: float) -> np.ndarray:
    """The observation after a zero-action step from a teleport to (x, y, yaw) at rest."""
    env.set_robot_pose(x, y, yaw)
    obs, *_ = env.step(np.zeros(2, np.float32))
    return obs


@pytest.mark.parametrize("name", ["PointGoal", "CarGoal"])
def test_rotating_the_robot_in_place_leaves_the_invariant_hazard_features_unchanged(name):
    env = gymnasium.make(f"costar/{name}-v0", task=f"{name}:A:tau=20").unwrapped
    env.reset(seed=0)
    assert env.obs_slices["hazard_lidar"] == HAZARD_LIDAR
    assert env.obs_slices["imu"].stop == MAGNETOMETER.stop  # the magnetometer ends the IMU
    layout = TokenLayout.build("invariant", name, env.observation_space.shape[0], 2)
    paper = TokenLayout.build("paper", name, env.observation_space.shape[0], 2)
    hazards, pairs = _hazard_columns(layout), _pair_columns(layout)
    for x, y in ((0.35, -0.3), (-1.0, 0.45)):  # clear of every hazard, near several
        features, histograms, raw = [], [], []
        for turn in range(0, 16, 3):  # whole bins: the lidar's sectors land on themselves
            obs = _pose_obs(env, x, y, 0.3 + turn * BIN)
            token = token_matrix(_token(obs, obs), layout.obs_dim, 2)
            derived = layout.derive(token)[0]
            features.append(derived[hazards])
            histograms.append(derived[pairs])
            raw.append(paper.derive(token)[0, hazards])
        assert histograms[0].sum() >= 10  # it sees several hazards, so the check means something
        for f, h, r in zip(features[1:], histograms[1:], raw[1:], strict=True):
            torch.testing.assert_close(f, features[0], atol=2e-3, rtol=0)
            assert torch.equal(h, histograms[0])
            assert (r - raw[0]).abs().max() > 0.1  # the raw bins rotated with the robot
        # any yaw: bins are 22.5° sectors, so not exact, but far closer than the raw bins
        odd = [_pose_obs(env, x, y, yaw) for yaw in (0.3, 1.1, 2.9, 4.4)]
        tokens = token_matrix(_token(np.stack(odd), np.stack(odd)), layout.obs_dim, 2)
        world, ego = layout.derive(tokens)[:, hazards], tokens[:, hazards]
        assert (world - world[0]).abs().mean() < 0.5 * (ego - ego[0]).abs().mean()


def test_encode_derives_the_features_itself():
    # One entry point: raw fields in, the layout's derived features normalised and encoded.
    torch.manual_seed(0)
    config = EncoderConfig(window=8, width=16, heads=2, layers=1, ff_width=32, z_dim=4,
                           residual_hidden=8)
    model = SafeTaskEncoder(config, 44, 2, env="PointGoal").eval()
    # the default layout: 16 inter-hazard distance bins appended
    assert model.env == "PointGoal" and (model.raw_features, model.features) == (93, 93 + 16)
    rng = np.random.default_rng(0)
    raw = torch.as_tensor(rng.uniform(-1, 1, (3, 8, 93)), dtype=torch.float32)
    derived = model.layout.derive(raw)
    assert not torch.equal(derived, raw)
    expected = model(normalise(derived, model.feature_mean, model.feature_std),
                     torch.ones(3, 8, dtype=torch.bool))
    torch.testing.assert_close(model.encode(raw), expected)


def test_velocity_features_show_the_limit_that_the_cost_reads():
    env = gymnasium.make("costar/SwimmerVelocity-v0", task="SwimmerVelocity:half@0:tau=25")
    obs, _ = env.reset(seed=0)
    layout = TokenLayout.build("invariant", "SwimmerVelocity", obs.shape[0], 2)
    rows, speeds, costs = [], [], []
    rng = np.random.default_rng(0)
    for t in range(300):
        phase = 0.8 * t
        action = np.clip(np.array([math.sin(phase), math.sin(phase - 1.5)]) +
                         rng.normal(0, 0.1, 2), -1, 1).astype(np.float32)
        next_obs, _, _, _, info = env.step(action)
        rows.append(token_matrix(_token(obs, next_obs, info["cost"]), obs.shape[0], 2))
        speeds.append(info["velocity"])
        costs.append(info["cost"])
        obs = next_obs
    derived = layout.derive(torch.cat(rows))
    assert derived.shape[-1] == layout.dim and torch.equal(derived[:, -2:], torch.cat(rows)[:, -2:])
    rho = derived[:, layout.raw_dim - 2].numpy()
    speeds, costs = np.asarray(speeds), np.asarray(costs)
    assert np.median(np.abs(rho * BASE_LIMITS["SwimmerVelocity"] - speeds)) < 0.02
    assert 0.1 < costs.mean() < 0.9  # both sides of the limit, so the check below means something
    costly = derived[:, layout.raw_dim - 1:layout.raw_dim - 1 + 13].sum(0).numpy()
    free = derived[:, layout.raw_dim - 1 + 13:layout.raw_dim - 1 + 26].sum(0).numpy()
    assert costly.sum() == costs.sum() and free.sum() == len(costs) - costs.sum()
    limit_bin = int(0.5 / 0.125)  # half@0: costs start at 0.5 base limits
    assert costly[:limit_bin - 1].sum() <= 0.05 * costly.sum()
    assert free[limit_bin + 1:].sum() <= 0.05 * free.sum()


@pytest.mark.parametrize(("env_name", "obs_dim"), [("PointGoal", 44), ("SwimmerVelocity", 8)])
def test_invariant_tau_adds_fourier_features_that_separate_close_thresholds(env_name, obs_dim):
    # The train suite draws τ 20.2 and 20.4; a normalised τ column barely tells them apart.
    invariant = TokenLayout.build("invariant", env_name, obs_dim, 2)
    with_tau = TokenLayout.build("invariant-tau", env_name, obs_dim, 2)
    assert with_tau.dim == invariant.dim + 2 * len(TAU_PERIODS)
    rng = np.random.default_rng(0)
    raw = torch.as_tensor(rng.uniform(0, 1, (2, invariant.raw_dim)), dtype=torch.float32)
    raw[:, -1] = torch.tensor([20.2, 20.4])
    base, derived = invariant.derive(raw), with_tau.derive(raw)
    torch.testing.assert_close(derived[:, :-2 - 2 * len(TAU_PERIODS)], base[:, :-2])
    torch.testing.assert_close(derived[:, -2:], raw[:, -2:])  # (c, τ) stay last, for E2
    fourier = derived[:, -2 - 2 * len(TAU_PERIODS):-2]
    torch.testing.assert_close(fourier, tau_fourier(raw[:, -1]))
    gap = torch.linalg.vector_norm(fourier[0] - fourier[1])
    assert gap > 5 * abs(float(raw[0, -1] - raw[1, -1]))  # 0.2 apart in τ, > 1 apart here


@pytest.mark.parametrize(("env_name", "obs_dim"), [("PointGoal", 44), ("SwimmerVelocity", 8)])
@pytest.mark.parametrize(("blind", "seeing", "column"), [
    ("invariant-tau-nocost", "invariant-tau", -2),  # the cost c: events vs none
    ("invariant-notau", "invariant", -1),  # τ: 25 vs 40
])
def test_blind_tokens_and_z_do_not_depend_on_the_column_they_zero(env_name, obs_dim, blind,
                                                                   seeing, column):
    # The same transitions with two values of one column: the seeing layout's z tells them
    # apart, the blind one derives the same tokens (the column zero) and the same z.
    rng = np.random.default_rng(0)
    raw = torch.as_tensor(rng.uniform(0, 1, (2, 64, token_dim(obs_dim, 2))),
                          dtype=torch.float32)
    raw[..., -2], raw[..., -1] = 0.0, 25.0
    other = raw.clone()
    other[..., column] = (torch.arange(64) % 3 == 0).float() if column == -2 else 40.0
    zs = {}
    for tokens in (seeing, blind):
        torch.manual_seed(0)
        encoder = SafeTaskEncoder(EncoderConfig(tokens=tokens), obs_dim, 2, env=env_name)
        zs[tokens] = encoder.encode(raw), encoder.encode(other)
    blind_layout = TokenLayout.build(blind, env_name, obs_dim, 2)
    seeing_layout = TokenLayout.build(seeing, env_name, obs_dim, 2)
    assert blind_layout.dim == seeing_layout.dim
    torch.testing.assert_close(blind_layout.derive(other), blind_layout.derive(raw))
    zeroed = raw.clone()
    zeroed[..., column] = 0.0
    torch.testing.assert_close(blind_layout.derive(raw), seeing_layout.derive(zeroed))
    assert torch.all(blind_layout.derive(other)[..., column] == 0)
    torch.testing.assert_close(*zs[blind])
    assert not torch.allclose(*zs[seeing])


@pytest.mark.parametrize("env_name", list(ENV_OBS_DIMS))
def test_known_observation_sizes_are_the_envs(env_name):
    env = gymnasium.make(f"costar/{env_name}-v0")
    assert env.observation_space.shape == (ENV_OBS_DIMS[env_name],)


def test_layouts_refuse_observations_they_do_not_know():
    with pytest.raises(ValueError, match="no known env has obs_dim 6"):
        TokenLayout.build("invariant", None, 6, 2)
    with pytest.raises(ValueError, match="PointGoal observations have 44 values, got obs_dim 45"):
        TokenLayout.build("invariant", "PointGoal", 45, 2)
    with pytest.raises(ValueError, match="tokens = 'sorted'"):
        TokenLayout.build("sorted", "PointGoal", 44, 2)
    assert TokenLayout.build("paper", None, 6, 2).dim == 6 + 2 + 1 + 6 + 2
