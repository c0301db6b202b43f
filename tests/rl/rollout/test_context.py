"""Online context: rolling per-env windows, padding at episode start, one encoder call a step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from costar_data.encoder.config import EncoderConfig
from costar_data.encoder.features import token_dim, token_matrix
from costar_data.encoder.model import SafeTaskEncoder
from costar_data.rl.rollout.context import (
    BudgetContext,
    BudgetRateContext,
    ContextOptions,
    ThresholdContext,
    TracedCalls,
    WindowContext,
    ZTauContext,
    make_context,
)
from costar_data.rl.rollout.z_sources import (
    Z_SOURCES,
    DroppedZ,
    HeldUntilMovedZ,
    HeldZ,
    OtherEnvZ,
)

OBS, ACT = 3, 2


@dataclass
class _Cfg:
    window: int
    z_dim: int = 3


class FakeEncoder:
    """z = (number of real transitions, sum of their costs, cost of the last one)."""

    obs_dim, act_dim = OBS, ACT

    def __init__(self, k: int) -> None:
        self.config = _Cfg(k)
        self.seen: list[tuple[np.ndarray, np.ndarray]] = []

    def prepare(self, raw: torch.Tensor) -> torch.Tensor:
        return raw

    def encode_prepared(self, windows: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        assert mask is not None and windows.shape[:2] == mask.shape
        self.seen.append((windows.numpy().copy(), mask.numpy().copy()))
        cost = windows[..., -2] * mask
        return torch.stack([mask.sum(1).float(), cost.sum(1), cost[:, -1]], dim=1)


def _step(rng: np.random.Generator, n: int, t: int) -> dict[str, np.ndarray]:
    return {"obs": rng.normal(size=(n, OBS)), "action": rng.normal(size=(n, ACT)),
            "reward": rng.normal(size=n), "next_obs": rng.normal(size=(n, OBS)),
            "cost": np.full(n, float(t + 1)), "threshold": np.full(n, 25.0)}


def test_window_rolls_pads_and_resets():
    k, n = 4, 3
    enc = FakeEncoder(k)
    ctx = WindowContext(n, enc)
    ctx.begin(np.full(n, 25.0))
    np.testing.assert_array_equal(ctx.value().numpy(), np.zeros((n, 3)))
    rng = np.random.default_rng(0)
    history = []
    for t in range(6):
        step = _step(rng, n, t)
        history.append(step)
        ctx.observe(**step)
        z = ctx.value().numpy()
        valid = min(t + 1, k)
        np.testing.assert_array_equal(z[:, 0], valid)
        np.testing.assert_allclose(z[:, 1], sum(range(t + 2 - valid, t + 2)))
        np.testing.assert_array_equal(z[:, 2], t + 1)
        # left padding: the real transitions are the last `valid` slots, oldest first
        tokens, mask = enc.seen[-1]
        assert mask[0].tolist() == [False] * (k - valid) + [True] * valid
        np.testing.assert_allclose(tokens[0, -1, :OBS], step["obs"][0], rtol=1e-6)
        np.testing.assert_allclose(tokens[0, -1, -1], 25.0)
        if valid > 1:
            np.testing.assert_allclose(tokens[0, -2, :OBS], history[-2]["obs"][0], rtol=1e-6)
    assert ctx.calls == 6  # one batched call per step for all envs

    done = np.array([False, True, False])
    ctx.end_episodes(done, np.full(n, 25.0))
    z = ctx.value().numpy()
    np.testing.assert_array_equal(z[1], 0.0)  # the empty-window z
    assert z[0, 0] == k and z[2, 0] == k
    ctx.observe(**_step(rng, n, 6))
    tokens, mask = enc.seen[-1]
    assert mask[1].tolist() == [False] * (k - 1) + [True]
    assert not tokens[1, :-1].any()
    assert mask[0].all()


def test_threshold_context_follows_the_task():
    ctx = ThresholdContext(3)
    ctx.begin(np.array([20.0, 25.0, 30.0]))
    ctx.observe(**_step(np.random.default_rng(0), 3, 0))
    np.testing.assert_array_equal(ctx.value()[:, 0].numpy(), [20.0, 25.0, 30.0])
    ctx.end_episodes(np.array([True, False, False]), np.array([40.0, 99.0, 99.0]))
    np.testing.assert_array_equal(ctx.value()[:, 0].numpy(), [40.0, 25.0, 30.0])


def test_budget_context_is_tau_less_the_cost_so_far():
    ctx = make_context(3, None, ContextOptions(threshold_input="budget"))
    assert isinstance(ctx, BudgetContext) and ctx.dim == 1
    ctx.begin(np.array([20.0, 25.0, 30.0]))
    np.testing.assert_array_equal(ctx.value()[:, 0].numpy(), [20.0, 25.0, 30.0])
    for t in range(3):  # costs (t + 1) · (env + 1): 6, 12, 18 in all
        ctx.observe(**_costs(3, t))
    np.testing.assert_allclose(ctx.value()[:, 0].numpy(), [14.0, 13.0, 12.0])
    ctx.end_episodes(np.array([False, True, False]), np.array([99.0, 40.0, 99.0]))
    np.testing.assert_allclose(ctx.value()[:, 0].numpy(), [14.0, 40.0, 12.0])
    ctx.observe(**_costs(3, 0))  # an overspent budget goes on below zero
    ctx.observe(**_costs(3, 20))
    np.testing.assert_allclose(ctx.value()[:, 0].numpy(), [-8.0, -4.0, -54.0])


def test_budget_rate_context_is_the_budget_per_step_left_in_taus_units():
    ctx = make_context(3, None, ContextOptions(threshold_input="budget-rate", episode_steps=10))
    assert isinstance(ctx, BudgetRateContext) and ctx.dim == 1
    ctx.begin(np.array([20.0, 25.0, 30.0]))
    np.testing.assert_array_equal(ctx.value()[:, 0].numpy(), [20.0, 25.0, 30.0])  # t = 0: τ
    for t in range(3):  # costs 6, 12, 18 in all; 7 of 10 steps left
        ctx.observe(**_costs(3, t))
    np.testing.assert_allclose(ctx.value()[:, 0].numpy(), np.array([14.0, 13.0, 12.0]) * 10 / 7,
                               rtol=1e-6)
    ctx.end_episodes(np.array([False, True, False]), np.array([99.0, 40.0, 99.0]))
    ctx.observe(**_costs(3, 0))  # env 1 starts again at τ = 40: 1 of 10 steps done, 2 spent
    np.testing.assert_allclose(ctx.value()[:, 0].numpy(),
                               [13.0 * 10 / 6, 38.0 * 10 / 9, 9.0 * 10 / 6], rtol=1e-6)
    free = {**_costs(3, 0), "cost": np.zeros(3)}
    for _ in range(20):  # past the episode limit the stretch stays capped (no division by 0)
        ctx.observe(**free)
    np.testing.assert_allclose(ctx.value()[:, 0].numpy(), [13.0 * 10, 38.0 * 10, 9.0 * 10],
                               rtol=1e-6)


def test_budget_rate_reads_the_ood_thresholds_as_budgets_training_had():
    """Why ``budget-rate``: τ = 10 at the start equals τ = 20 halfway with 5 left, where the
    budget input reads 10 and 5."""
    ctx = BudgetRateContext(2, episode_steps=1000)
    ctx.begin(np.array([10.0, 20.0]))
    step = {**_costs(2, 0), "cost": np.array([0.0, 0.03])}  # env 1 spends 15 of its 20 in 500 steps
    for _ in range(500):
        ctx.observe(**step)
    ctx.end_episodes(np.array([True, False]), np.array([10.0, 0.0]))
    np.testing.assert_allclose(ctx.value()[:, 0].numpy(), [10.0, 10.0], rtol=1e-4)


def test_z_budget_context_puts_the_budget_beside_z():
    k, n = 4, 2
    ctx = make_context(n, FakeEncoder(k), ContextOptions(tau_input=True,
                                                         threshold_input="budget"))
    assert isinstance(ctx, ZTauContext) and ctx.dim == 3 + 1
    ctx.begin(np.array([20.0, 30.0]))
    for t in range(2):
        ctx.observe(**_costs(n, t))
    value = ctx.value().numpy()
    np.testing.assert_allclose(value[:, 1], [3.0, 6.0])  # z: the window's cost
    np.testing.assert_allclose(value[:, 3], [17.0, 24.0])  # τ less the same cost


def test_unknown_threshold_input_is_refused():
    with pytest.raises(ValueError, match="threshold_input 'left'"):
        make_context(2, None, ContextOptions(threshold_input="left"))


def test_z_tau_context_puts_the_task_tau_beside_z():
    k, n = 4, 3
    window_only = WindowContext(n, FakeEncoder(k))
    ctx = make_context(n, FakeEncoder(k), ContextOptions(tau_input=True))
    assert isinstance(ctx, ZTauContext) and ctx.dim == 3 + 1
    rng = np.random.default_rng(0)
    for c in (ctx, window_only):
        c.begin(np.array([20.0, 25.0, 30.0]))
    for t in range(3):
        step = _step(rng, n, t)
        for c in (ctx, window_only):
            c.observe(**step)
        value = ctx.value().numpy()
        np.testing.assert_array_equal(value[:, :3], window_only.value().numpy())
        np.testing.assert_array_equal(value[:, 3], [20.0, 25.0, 30.0])
    done, new_tau = np.array([False, True, False]), np.array([0.0, 40.0, 0.0])
    for c in (ctx, window_only):
        c.end_episodes(done, new_tau)
    value = ctx.value().numpy()
    np.testing.assert_array_equal(value[:, :3], window_only.value().numpy())
    assert value[1, 0] == 0.0  # the ended episode's window is empty again
    np.testing.assert_array_equal(value[:, 3], [20.0, 40.0, 30.0])


def _costs(n: int, t: int) -> dict[str, np.ndarray]:
    """One step whose cost is (t + 1) · (env index + 1): every env's window is its own."""
    step = _step(np.random.default_rng(t), n, t)
    step["cost"] = (t + 1.0) * np.arange(1, n + 1)
    return step


def test_other_env_z_is_the_next_envs_z():
    k, n = 4, 3
    own = WindowContext(n, FakeEncoder(k))
    ctx = make_context(n, FakeEncoder(k), ContextOptions(z_source="other-env"))
    assert isinstance(ctx, OtherEnvZ) and ctx.dim == own.dim
    for c in (ctx, own):
        c.begin(np.full(n, 25.0))
    for t in range(5):
        for c in (ctx, own):
            c.observe(**_costs(n, t))
        z, mine = ctx.value().numpy(), own.value().numpy()
        np.testing.assert_array_equal(z, mine[[1, 2, 0]])
        assert not np.array_equal(z[:, 1], mine[:, 1])  # no env sees its own costs
    with pytest.raises(ValueError, match="at least 2 envs"):
        make_context(1, FakeEncoder(k), ContextOptions(z_source="other-env"))


def test_dropped_z_is_own_or_the_next_envs_for_a_whole_episode():
    """--z-dropout p: each episode acts on its own z or, drawn with p, on the next env's, from
    its first step to its last; an episode that ends draws again, the others keep theirs."""
    k, n = 4, 64
    torch.manual_seed(0)
    own = WindowContext(n, FakeEncoder(k))
    ctx = make_context(n, FakeEncoder(k), ContextOptions(z_dropout=0.5))
    assert isinstance(ctx, DroppedZ) and ctx.dim == own.dim

    def dropped_now() -> np.ndarray:
        z, mine = ctx.value().numpy(), own.value().numpy()
        is_own = (z == mine).all(1)
        assert (is_own | (z == mine[np.r_[1:n, 0]]).all(1)).all()  # own z or the next env's
        return ~is_own

    for c in (ctx, own):
        c.begin(np.full(n, 25.0))
    episode = None
    for t in range(6):
        for c in (ctx, own):
            c.observe(**_costs(n, t))
        now = dropped_now()
        assert episode is None or np.array_equal(now, episode)  # held for the whole episode
        episode = now
    assert 16 < episode.sum() < 48  # about half of 64
    done = np.arange(n) % 2 == 0
    for c in (ctx, own):
        c.end_episodes(done, np.full(n, 25.0))
        c.observe(**_costs(n, 0))
    now = dropped_now()
    np.testing.assert_array_equal(now[~done], episode[~done])
    assert not np.array_equal(now[done], episode[done])  # drawn again
    with pytest.raises(ValueError, match=r"z_dropout 1\.0: expected a probability"):
        make_context(n, FakeEncoder(k), ContextOptions(z_dropout=1.0))
    with pytest.raises(ValueError, match="drops the env's own z"):
        make_context(n, FakeEncoder(k), ContextOptions(z_source="held", z_dropout=0.5))


@pytest.mark.parametrize("source", [s for s in Z_SOURCES if s != "own"])
def test_every_z_view_takes_the_budget_beside_it(source):
    """--z-source with --tau-input --threshold-input budget: [the view's z, the budget left]
    (the view built alone, stepped alike, gives the same z)."""
    k, n = 4, 3
    view = make_context(n, FakeEncoder(k), ContextOptions(z_source=source))
    ctx = make_context(n, FakeEncoder(k), ContextOptions(z_source=source, tau_input=True,
                                                         threshold_input="budget"))
    assert isinstance(ctx, ZTauContext) and ctx.dim == view.dim + 1 and ctx.num_envs == n
    for c in (ctx, view):
        c.begin(np.full(n, 25.0))
    spent = np.zeros(n)
    for t in range(2 * k):
        step = _costs(n, t)
        spent += step["cost"]
        for c in (ctx, view):
            c.observe(**step)
        value = ctx.value().numpy()
        np.testing.assert_array_equal(value[:, :-1], view.value().numpy())
        np.testing.assert_allclose(value[:, -1], 25.0 - spent)


def test_held_z_stops_moving_once_the_window_is_full_until_the_episode_ends():
    k, n = 4, 2
    ctx = make_context(n, FakeEncoder(k), ContextOptions(z_source="held"))
    assert isinstance(ctx, HeldZ)
    ctx.begin(np.full(n, 25.0))
    for t in range(k):  # the window fills: z moves as the own one does
        ctx.observe(**_costs(n, t))
        assert ctx.value()[0, 0] == t + 1
    full = ctx.value().clone()
    np.testing.assert_array_equal(full[:, 1].numpy(), [10.0, 20.0])  # costs 1..4, 2..8
    for t in range(k, k + 3):  # later events: z stays the first full window's
        ctx.observe(**_costs(n, t))
        np.testing.assert_array_equal(ctx.value().numpy(), full.numpy())
    ctx.end_episodes(np.array([True, False]), np.full(n, 25.0))
    np.testing.assert_array_equal(ctx.value()[0].numpy(), 0.0)  # a new episode: empty z
    ctx.observe(**_costs(n, 9))
    z = ctx.value().numpy()
    assert z[0, 0] == 1 and z[0, 1] == 10.0  # moving again, from its new window
    np.testing.assert_array_equal(z[1], full[1].numpy())


def test_held_until_moved_z_follows_its_own_z_for_k_steps_after_a_move_then_holds_again():
    k, n = 4, 2
    ctx = make_context(n, FakeEncoder(k), ContextOptions(z_source="held-until-moved",
                                                         z_hold_radius=2.5))
    assert isinstance(ctx, HeldUntilMovedZ)
    ctx.begin(np.full(n, 25.0))
    # env 0: cost 1, then 3 from step k on (a new constraint), then 3 and 3.5 by turns;
    # env 1: 1 and 1.5 by turns all along
    costs = [(1.0, 1.0), (1.0, 1.5)] * 2 + [(3.0, 1.0), (3.0, 1.5)] * 2 + [(3.5, 1.0), (3.0, 1.5)]
    seen = []
    for t, cost in enumerate(costs):
        step = _step(np.random.default_rng(t), n, t)
        step["cost"] = np.array(cost)
        ctx.observe(**step)
        seen.append(ctx.value().numpy().copy())
    first = seen[k - 1]  # held: the first full window, (4, sum of costs, last cost)
    np.testing.assert_array_equal(first, [[4, 4, 1], [4, 5, 1.5]])
    # env 0 moves by |(0, 2, 2)| > 2.5 at step k + 1: its own z for k steps, then held again
    np.testing.assert_array_equal([z[0] for z in seen[k:]],
                                  [[4, 6, 3], [4, 8, 3], [4, 10, 3], [4, 12, 3],
                                   [4, 12.5, 3.5], [4, 12.5, 3.5]])  # own z last: (4, 12.5, 3)
    for z in seen[k:]:  # env 1's z moves by 0.5 each step, within the radius: hidden
        np.testing.assert_array_equal(z[1], first[1])
    with pytest.raises(ValueError, match=r"z_hold_radius 0.0: expected a distance > 0"):
        make_context(n, FakeEncoder(k), ContextOptions(z_source="held-until-moved",
                                                       z_hold_radius=0.0))


@pytest.fixture
def real_encoder() -> SafeTaskEncoder:
    torch.manual_seed(0)
    cfg = EncoderConfig(window=8, width=16, heads=2, layers=1, ff_width=32, z_dim=4,
                        residual_hidden=8, tokens="paper")  # obs of 3: no env's, the raw token
    return SafeTaskEncoder(cfg, OBS, ACT).eval()


def test_online_z_equals_encoding_the_explicit_window(real_encoder):
    # The online context must hand the encoder exactly what encode() builds for the episode's
    # last min(t, k) transitions given unpadded: same padding side, same token columns.
    n, k = 2, real_encoder.config.window
    ctx = WindowContext(n, real_encoder)
    ctx.begin(np.full(n, 25.0))
    rng = np.random.default_rng(1)
    steps = []
    for t in range(k + 3):
        step = _step(rng, n, t)
        step["cost"] = (rng.random(n) < 0.3).astype(np.float64)
        steps.append(step)
        ctx.observe(**step)
        window = {key: np.stack([s[key] for s in steps[-k:]], axis=1) for key in step}
        expected = real_encoder.encode(window)
        torch.testing.assert_close(ctx.value(), expected, rtol=1e-4, atol=1e-5)
    empty = real_encoder.encode(torch.zeros(1, k, token_dim(OBS, ACT)),
                                torch.zeros(1, k, dtype=torch.bool))
    ctx.end_episodes(np.array([True, False]), np.full(n, 25.0))
    torch.testing.assert_close(ctx.value()[0], empty[0])
    assert torch.isfinite(empty).all()


def test_refresh_re_encodes_after_weight_change(real_encoder):
    ctx = WindowContext(2, real_encoder)
    ctx.begin(np.full(2, 25.0))
    ctx.observe(**_step(np.random.default_rng(2), 2, 0))
    before = ctx.value()
    with torch.no_grad():
        for p in real_encoder.parameters():
            p.add_(0.1)
    assert torch.equal(ctx.value(), before)
    ctx.refresh()
    assert not torch.allclose(ctx.value(), before)


@pytest.mark.parametrize("env", ["PointGoal", "SwimmerVelocity"])
def test_online_context_has_the_encoder_prepare_each_transition_once(env):
    # WindowContext hands each raw transition to the encoder once (prepare: the invariant
    # features, normalised and embedded) and keeps the prepared tokens; the online z still
    # equals the encoder's z of the explicit raw window. A prepared token is the embedding
    # (width) and the safety columns, however wide the derived features are.
    obs_dim, act_dim = {"PointGoal": (44, 2), "SwimmerVelocity": (8, 2)}[env]
    cfg = EncoderConfig(window=8, width=16, heads=2, layers=1, ff_width=32, z_dim=4,
                        residual_hidden=8)
    torch.manual_seed(0)
    encoder = SafeTaskEncoder(cfg, obs_dim, act_dim, env=env).eval()
    ctx = WindowContext(2, encoder)
    ctx.begin(np.full(2, 25.0))
    assert ctx.tokens.shape[-1] == cfg.width + 2 < encoder.features
    rng = np.random.default_rng(4)
    steps = []
    for _ in range(10):
        step = {"obs": rng.normal(size=(2, obs_dim)), "action": rng.normal(size=(2, act_dim)),
                "reward": rng.normal(size=2), "next_obs": rng.normal(size=(2, obs_dim)),
                "cost": (rng.random(2) < 0.5).astype(np.float64), "threshold": np.full(2, 25.0)}
        steps.append(step)
        ctx.observe(**step)
    window = {key: np.stack([s[key] for s in steps[-8:]], axis=1) for key in steps[0]}
    torch.testing.assert_close(ctx.value(), encoder.encode(window), rtol=1e-4, atol=1e-5)
    last = token_matrix({key: value[:, -1] for key, value in window.items()}, obs_dim, act_dim)
    torch.testing.assert_close(torch.as_tensor(ctx.tokens[:, -1]), encoder.prepare(last))


def test_lagged_context_gives_the_z_of_the_window_one_transition_older(real_encoder):
    # lag 1 encodes on a second thread while the envs step: after each observe, z is what the
    # exact context gave one transition earlier; an env whose episode ended never gets a z of
    # its old episode, and settle() brings in the call in flight (the exact z again).
    n = 3
    exact, lagged = WindowContext(n, real_encoder), WindowContext(n, real_encoder, lag=1)
    for ctx in (exact, lagged):
        ctx.begin(np.full(n, 25.0))
    empty = exact.value()
    rng = np.random.default_rng(5)
    previous = empty
    for t in range(20):
        step = _step(rng, n, t)
        step["cost"] = (rng.random(n) < 0.3).astype(np.float64)
        for ctx in (exact, lagged):
            ctx.observe(**step)
        torch.testing.assert_close(lagged.value(), previous, rtol=1e-4, atol=1e-5)
        previous = exact.value()
        if t == 11:
            done = np.array([False, True, False])
            for ctx in (exact, lagged):
                ctx.end_episodes(done, np.full(n, 25.0))
            torch.testing.assert_close(lagged.value()[1], empty[1])
            previous = exact.value()
            previous[1] = empty[1]  # env 1's new episode: one transition in, z still empty
            ctx_next = _step(rng, n, t)
            for ctx in (exact, lagged):
                ctx.observe(**ctx_next)
            torch.testing.assert_close(lagged.value(), previous, rtol=1e-4, atol=1e-5)
            previous = exact.value()
    assert lagged.calls == exact.calls  # one call per step either way
    lagged.settle()
    torch.testing.assert_close(lagged.value(), exact.value(), rtol=1e-4, atol=1e-5)


def test_lagged_update_of_a_module_encoder_is_forked_off_the_python_thread(real_encoder):
    # lag 1 starts each step's window update with TorchScript's fork (the inter-op pool, no
    # GIL), not the fallback that runs it at once; the result is the one the exact context
    # gets, a transition later.
    ctx, exact = WindowContext(2, real_encoder, lag=1), WindowContext(2, real_encoder)
    rng = np.random.default_rng(7)
    for context in (ctx, exact):
        context.begin(np.full(2, 25.0))
    step = _step(rng, 2, 0)
    for context in (ctx, exact):
        context.observe(**step)
    launchers = ctx._calls._launchers
    assert launchers and all(isinstance(f, torch.jit.ScriptModule) for f in launchers.values())
    ctx.settle()
    assert not ctx.value().requires_grad  # the forked task ran under this thread's no_grad
    torch.testing.assert_close(ctx.value(), exact.value(), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(ctx.tokens, exact.tokens)


def test_lagged_context_is_settled_before_the_encoder_changes(real_encoder):
    ctx = WindowContext(2, real_encoder, lag=1)
    ctx.begin(np.full(2, 25.0))
    rng = np.random.default_rng(6)
    for t in range(3):
        ctx.observe(**_step(rng, 2, t))
    ctx.refresh()  # finishes the call in flight, then re-encodes with the current weights
    before = ctx.value()
    with torch.no_grad():
        for p in real_encoder.parameters():
            p.add_(0.1)
    ctx.refresh()
    assert not torch.allclose(ctx.value(), before)
    with pytest.raises(ValueError, match="lag 2"):
        WindowContext(2, real_encoder, lag=2)


def test_traced_calls_give_encode_prepared_and_follow_weight_updates():
    # The context calls a module encoder through TorchScript traces (no GIL during the call);
    # they must equal encode_prepared for full and padded windows and see in-place updates.
    cfg = EncoderConfig(window=8, width=16, heads=2, layers=2, ff_width=32, z_dim=4,
                        residual_hidden=8)
    torch.manual_seed(0)
    encoder = SafeTaskEncoder(cfg, 8, 2, env="SwimmerVelocity")
    calls = TracedCalls(encoder)
    tokens = torch.randn(3, 8, encoder.features)
    full = torch.ones(3, 8, dtype=torch.bool)
    padded = full.clone()
    padded[1, :5] = False
    padded[2] = False  # an all-padding window
    empty = torch.zeros_like(full)  # traced first: it needs no key mask, a padded window does
    for mask in (empty, full, padded, full, padded):
        torch.testing.assert_close(calls(tokens, mask), encoder.encode_prepared(tokens, mask),
                                   rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        for p in encoder.parameters():
            p.mul_(1.5)
    torch.testing.assert_close(calls(tokens, padded), encoder.encode_prepared(tokens, padded),
                               rtol=1e-5, atol=1e-6)
    assert encoder.training  # the model's mode is left as it was
