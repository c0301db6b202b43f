"""Online context for the policy: z from each env's current episode, or the task's τ.

``WindowContext`` (COSTAR) keeps, for each env of a vector env, a rolling window of its current
episode's last k transitions (s, a, r, s', c, τ), left-padded and masked at the episode start
exactly as the encoder's ``encode`` pads short windows, and cleared when the episode ends. Each
transition is handed to the encoder raw once, when it arrives (``encoder.prepare`` derives,
normalises and embeds its token features), and the window keeps the prepared tokens, so a step
prepares N tokens instead of N·k; all envs' windows then go through the encoder in one batched call
(``encode_prepared``). The z equals ``encoder.encode`` of the explicit raw window.
``ThresholdContext`` (MCRPO/MCUP) is the same interface over τ alone, and ``ZTauContext``
(COSTAR with ``--tau-input``) over both, [z, τ]. ``BudgetContext`` (``--threshold-input
budget``) puts the episode's remaining budget τ − (cost so far) where τ would be, and
``BudgetRateContext`` (``budget-rate``) that budget per step left, in τ's units.
``rollout.z_sources`` holds the diagnostic views of z (``--z-source``) that take one thing out
of it.

With ``lag=1`` the step's window update runs on another core while the envs step: ``observe``
starts it on torch's inter-op thread pool (prepare the new transitions, shift the windows, the
batched call: :func:`advance_windows`, one TorchScript trace started by ``torch.jit.fork``) and
takes the z of the windows one transition older, so the policy acts on z of each env's last k
transitions up to the previous one, and the encoder is off the step's critical path (it
overlaps the env step and the policy on a second core). A z computed for an episode that has
since ended is never used: that env gets the empty-window z, as an episode's first steps do.
The update runs as a trace with no Python in it (:class:`TracedCalls`): eager PyTorch takes the
GIL back between its ~100 small ops, so a call on a Python thread waited for the env step's
Python and overlapped nothing; a trace on a Python thread still takes the GIL to start and to
return, which slowed this thread's policy and env step (benchmarks/results/rollout.md).

The loop drives either one the same way, per step::

    ctx = context.value()                 # [N, dim] for the action
    ... step the envs ...
    context.observe(obs, action, reward, next_obs, cost, threshold)
    next_ctx = context.value()            # context of s' (bootstraps truncated episodes)
    context.end_episodes(done, new_threshold)

and calls ``context.settle()`` when the rollout ends, before anything changes the encoder.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from costar_data.encoder.features import token_dim, token_matrix
from costar_data.envs import EPISODE_STEPS
from costar_data.rl.rollout.z_sources import HeldZ, OtherEnvZ, WindowView, ZWindow, z_view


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


def advance_windows(encoder: Encoder, tokens: torch.Tensor, row: torch.Tensor,
                    mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One step of every env's window: prepared ``tokens`` [N, k, ·] shifted one slot left,
    the raw transition ``row`` [N, F] prepared into the last slot, and every slot where
    ``mask`` [N, k] (the windows' mask after the step) is False zeroed, so a window cleared at
    an episode end holds only padding; returns the new tokens and their z [N, z_dim]."""
    new = encoder.prepare(row).unsqueeze(1)
    tokens = torch.cat([tokens[:, 1:], new], dim=1) * mask.unsqueeze(-1)
    return tokens, encoder.encode_prepared(tokens, mask)


def _full_or_empty(mask: torch.Tensor) -> bool:
    """Whether every window is wholly real or wholly padding (attention needs no key mask)."""
    return bool((mask.all(dim=1) | ~mask.any(dim=1)).all())


class TracedCalls:
    """``module.encode_prepared`` and :func:`advance_windows` of the module as TorchScript
    traces.

    Each gets one trace per (batch size, whether every window is full or empty): the inference
    path branches on that (attention needs a key mask only for a partly padded window), and a
    trace fixes the branch. A step's whole window update (deriving the new transition's token
    features with dozens of small ops, the shift, the encoder call) is one trace, so it runs in
    C++ without the GIL from start to end. The traces share the module's parameters and
    buffers, so in-place weight updates (finetuning, a broadcast ``load_state_dict``) reach
    them."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module
        self._advance = functools.partial(advance_windows, module)
        self._traces: dict[tuple[object, ...], Callable[..., Any]] = {}
        self._launchers: dict[tuple[object, ...], Callable[..., torch.Future]] = {}

    def __call__(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self._run(("encode_prepared", int(tokens.shape[0]), _full_or_empty(mask)),
                         self.module.encode_prepared, tokens, mask)

    def advance(self, tokens: torch.Tensor, row: torch.Tensor, mask: torch.Tensor,
                full: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`advance_windows`; ``full``: whether every window is wholly real after the step
        (the caller knows it from its own mask; after a step no window is empty)."""
        return self._run(("advance", int(tokens.shape[0]), full), self._advance,
                         tokens, row, mask)

    def launch_advance(self, tokens: torch.Tensor, row: torch.Tensor, mask: torch.Tensor,
                       full: bool) -> torch.Future:
        """:meth:`advance` started on torch's inter-op thread pool (``torch.jit.fork`` from a
        scripted launcher): it runs there with no Python and no GIL at all, where a Python
        worker thread needs the GIL to start and to return, and takes it from this thread's
        step in the middle of its work. Runs here and now where TorchScript is gone."""
        key = ("advance", int(tokens.shape[0]), full)
        launcher = self._launchers.get(key)
        if launcher is None:
            trace = self._traced(key, self._advance, (tokens, row, mask))
            launcher = self._launchers[key] = _launcher(trace)
        with torch.no_grad():  # the forked task runs with this thread's grad mode
            return launcher(tokens, row, mask)

    def _run(self, key: tuple[object, ...], function: Callable[..., Any],
             *args: torch.Tensor) -> Any:
        with torch.no_grad():
            return self._traced(key, function, args)(*args)

    def _traced(self, key: tuple[object, ...], function: Callable[..., Any],
                args: tuple[torch.Tensor, ...]) -> Callable[..., Any]:
        """``key``'s trace of ``function``, traced on ``args`` the first time."""
        trace = self._traces.get(key)
        if trace is None:
            with torch.no_grad():
                trace = self._traces[key] = self._trace(function, args)
        return trace

    def _trace(self, function: Callable[..., Any],
               args: tuple[torch.Tensor, ...]) -> Callable[..., Any]:
        """A trace of ``function`` (of the module) for these inputs; the function itself where
        TorchScript is gone (it is deprecated in torch 2.x: still there in the pinned 2.13,
        where it is what makes ``lag=1`` pay)."""
        try:
            with warnings.catch_warnings():  # branches are fixed per key, see above
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                warnings.simplefilter("ignore", DeprecationWarning)
                return torch.jit.trace(_Traced(self.module, function), args, check_trace=False)
        except (AttributeError, NotImplementedError):
            return function


class _EagerCalls:
    """:class:`TracedCalls`' interface for an encoder that is not a module: its own methods,
    called as they are (``launch_advance`` runs at once)."""

    def __init__(self, encoder: Encoder) -> None:
        self.encoder = encoder

    def __call__(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.encoder.encode_prepared(tokens, mask)

    def advance(self, tokens: torch.Tensor, row: torch.Tensor, mask: torch.Tensor,
                full: bool) -> tuple[torch.Tensor, torch.Tensor]:
        return advance_windows(self.encoder, tokens, row, mask)

    def launch_advance(self, tokens: torch.Tensor, row: torch.Tensor, mask: torch.Tensor,
                       full: bool) -> torch.Future:
        return torch.jit.fork(self.advance, tokens, row, mask, full)


class _Traced(nn.Module):
    """A function of a module as a module's forward, for ``torch.jit.trace`` (which records
    the parameters of the module it is given)."""

    def __init__(self, module: nn.Module, function: Callable[..., Any]) -> None:
        super().__init__()
        self.module = module
        self.function = function

    def forward(self, *args: torch.Tensor) -> Any:
        return self.function(*args)


class _Fork(nn.Module):
    """Starts ``function`` on the inter-op thread pool and returns its future (scripted: only
    TorchScript's ``fork`` runs asynchronously)."""

    def __init__(self, function: nn.Module) -> None:
        super().__init__()
        self.function = function

    def forward(self, tokens: torch.Tensor, row: torch.Tensor,
                mask: torch.Tensor) -> torch.jit.Future[tuple[torch.Tensor, torch.Tensor]]:
        return torch.jit.fork(self.function, tokens, row, mask)


def _launcher(function: Callable[..., Any]) -> Callable[..., torch.Future]:
    """``function``'s asynchronous launcher: a scripted :class:`_Fork` of a trace; for a plain
    function (no TorchScript), ``torch.jit.fork`` itself, which runs it at once."""
    if isinstance(function, torch.jit.ScriptModule):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # as _trace's
                return torch.jit.script(_Fork(function))
        except (AttributeError, NotImplementedError, RuntimeError):
            pass
    return functools.partial(torch.jit.fork, function)


@dataclass(frozen=True)
class ContextOptions:
    """How a run computes its context (``LoopConfig``'s ``z_lag``, ``tau_input``, ``z_source``,
    ``z_hold_radius``, ``threshold_input`` and, in training rollouts only, ``z_dropout``); what
    every place that builds a run's context needs besides the encoder."""

    z_lag: int = 0
    tau_input: bool = False
    z_source: str = "own"
    z_hold_radius: float = 2.0
    threshold_input: str = "tau"
    episode_steps: int = EPISODE_STEPS  # T of ``budget-rate``: the run's episode limit
    z_dropout: float = 0.0  # ``z_sources.DroppedZ``'s p; 0 wherever a policy is evaluated


THRESHOLD_INPUTS = ("tau", "budget", "budget-rate")
DEFAULT_CONTEXT = ContextOptions()  # COSTAR's z of each env's latest window, τ not beside it


def make_context(num_envs: int, encoder: Encoder | None,
                 options: ContextOptions = DEFAULT_CONTEXT) -> Context:
    """z of each env's window (COSTAR, ``encoder`` given; with ``tau_input``, [z, τ]; with a
    ``z_source`` other than ``own``, a diagnostic view of z: ``rollout.z_sources``) or its τ
    (MCRPO/MCUP); τ is the remaining budget where ``threshold_input`` is ``budget``."""
    if options.threshold_input not in THRESHOLD_INPUTS:
        raise ValueError(f"threshold_input {options.threshold_input!r}: expected one of "
                         f"{', '.join(THRESHOLD_INPUTS)}")
    threshold: ThresholdContext
    if options.threshold_input == "budget-rate":
        threshold = BudgetRateContext(num_envs, options.episode_steps)
    elif options.threshold_input == "budget":
        threshold = BudgetContext(num_envs)
    else:
        threshold = ThresholdContext(num_envs)
    if encoder is None:
        return threshold
    window = z_view(WindowContext(num_envs, encoder, lag=options.z_lag), options.z_source,
                    options.z_lag, options.z_hold_radius, options.z_dropout)
    return ZTauContext(window, threshold) if options.tau_input else window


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

    def settle(self) -> None:
        """Nothing runs in the background."""


class BudgetContext(ThresholdContext):
    """Context = the episode's remaining budget τ − (cost so far), one number per env
    (``--threshold-input budget``).

    τ itself is a constant the policy sees only inside the training τ range, and below it the
    policy does not spend less: MCRPO trained on τ 20–30 spends 0.64–1.09 times as much at
    τ = 10 as at 25 (benchmarks/results/tau-behaviour-mixture-PointGoal-4m.md). A τ = 10
    episode starts at a budget of 10, which a training episode reaches once it has spent 10–20
    of its τ, so a low τ is a state seen in training, not a new input (the state augmentation
    of Sauté RL, Sootla et al. 2022; ``--reward-shaping saute`` adds its reward shaping).
    Measured, it does not work: the policies barely respond to the budget and their cost is
    flat in τ, because the per-task Lagrangian's trade-off r − λ·c does not depend on the budget
    left (tau-behaviour-budget-PointGoal-4m.md); with Sauté's reward the critic depends on it
    but the actor barely does (tau-behaviour-saute-PointGoal-4m.md). A variant, off by default."""

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        """The step's cost comes off each env's budget."""
        self._tau[:, 0] -= torch.as_tensor(np.asarray(cost, np.float32))


class BudgetRateContext(BudgetContext):
    """Context = the budget left per step left, in τ's units: (τ − cost so far) · T / (T − t)
    after t of the episode's T steps (``--threshold-input budget-rate``), the τ an episode
    would have that spent at this rate from its start.

    The budget alone puts the OOD thresholds outside what training saw: trained on τ 20–30, a
    τ = 40 episode starts at a budget no training state had, and a τ = 10 episode has a budget
    of 10 with its whole episode ahead, where training reached 10 only halfway through. MCRPO
    on the budget, on 2 of 3 seeds, spent less at τ = 35–40 than at 30 and over τ + η at 10 or
    15 (tau-behaviour-saute-cost0.3-PointGoal-8m.md). The rate maps both into training's range:
    τ = 10 at t = 0 reads as a τ = 20 episode with 5 left at t = 500, τ = 40 at t = 0 as a τ = 30
    episode that spent nothing in its first 250 steps. T / (T − t) is capped at
    ``MAX_STRETCH``, so the last tenth of an episode does not blow the input (and its running
    normaliser) up. Measured with Sauté's reward and ``--overspent-cost 0.3``, it does not make
    cost follow τ: the mean action spends as much at τ = 10 as at 25 on every seed, at a higher
    return than on the budget (8.3 against 3.0–3.4 at 4M,
    tau-behaviour-saute-rate-cost0.3-PointGoal-4m.md). A variant, off by default."""

    MAX_STRETCH = 10.0

    def __init__(self, num_envs: int, episode_steps: int) -> None:
        super().__init__(num_envs)
        if episode_steps < 1:
            raise ValueError(f"episode_steps {episode_steps}: expected an integer >= 1")
        self.episode_steps = episode_steps
        self._steps = torch.zeros(num_envs, 1)

    def begin(self, thresholds: np.ndarray) -> None:
        super().begin(thresholds)
        self._steps.zero_()

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        super().observe(obs, action, reward, next_obs, cost, threshold)
        self._steps += 1

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        super().end_episodes(done, thresholds)
        self._steps[torch.as_tensor(np.asarray(done, bool)), 0] = 0

    def value(self) -> torch.Tensor:
        left = (self.episode_steps - self._steps).clamp(min=self.episode_steps / self.MAX_STRETCH)
        return self._tau * (self.episode_steps / left)


class WindowContext:
    """Context = z of each env's last k transitions of its current episode (COSTAR).

    Args:
        num_envs: N, envs of the vector env.
        encoder: the Safe Task Encoder (frozen or being finetuned; call ``refresh`` after its
            weights change).
        lag: 0, z of each window up to the transition just observed (the encoder call is on
            the step's critical path); 1, z of the windows one transition older, computed on
            torch's inter-op thread pool while the envs step.
    """

    def __init__(self, num_envs: int, encoder: Encoder, lag: int = 0) -> None:
        if lag not in (0, 1):
            raise ValueError(f"lag {lag}: expected 0 (latest window) or 1 (one transition older)")
        self.encoder = encoder
        self._calls = (TracedCalls(encoder) if isinstance(encoder, nn.Module)
                       else _EagerCalls(encoder))
        self.k = int(encoder.config.window)
        self.dim = int(encoder.config.z_dim)
        self.num_envs = num_envs
        self.obs_dim, self.act_dim = int(encoder.obs_dim), int(encoder.act_dim)
        width = encoder.prepare(torch.zeros(1, token_dim(self.obs_dim, self.act_dim))).shape[-1]
        # prepared tokens (derived, normalised and embedded by the encoder, one transition at
        # a time; zero where padded); with lag 1 those of the windows before the call in flight
        self.tokens = torch.zeros(num_envs, self.k, width)
        self.mask = np.zeros((num_envs, self.k), bool)  # the latest windows' (this thread's)
        self.calls = 0  # encoder calls so far (one per step, plus one per refresh)
        self._empty_z = self._encode_empty()
        self._z = self._empty_z.expand(num_envs, -1).clone()
        # lag 1: the call in flight, and each env's episode count when it was handed over
        self._episode = np.zeros(num_envs, np.int64)
        self._pending: tuple[torch.Future, np.ndarray] | None = None
        self.lag = lag

    def _encode_empty(self) -> torch.Tensor:
        """z of an episode's first step: a window with no real transition (same for all envs)."""
        tokens = torch.zeros(1, self.k, self.tokens.shape[-1])
        return self._calls(tokens, torch.zeros(1, self.k, dtype=torch.bool))[0]

    def _encode(self) -> torch.Tensor:
        self.calls += 1
        return self._calls(self.tokens, torch.from_numpy(self.mask))

    def _take_pending(self) -> torch.Tensor:
        """z of the windows handed over last (their tokens become the current ones); envs
        whose episode ended since get the empty z."""
        assert self._pending is not None
        call, episode = self._pending
        self._pending = None
        self.tokens, z = call.wait()
        z[torch.from_numpy(self._episode != episode)] = self._empty_z
        return z

    def begin(self, thresholds: np.ndarray) -> None:
        """All envs start an episode: empty windows."""
        self.settle()
        self.tokens.zero_()
        self.mask[:] = False
        self._episode += 1
        self._z = self._empty_z.expand(self.num_envs, -1).clone()

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        """Append one transition per env (``[N, ...]`` arrays) and re-encode every window; only
        the new transition is prepared (``encoder.prepare``), the window's others were when they
        arrived. With lag 1 the whole update (prepare, shift, encoder call) runs on the inter-op
        pool; this thread keeps only the windows' mask."""
        row = token_matrix({"obs": obs, "action": action, "reward": reward,
                            "next_obs": next_obs, "cost": cost, "threshold": threshold},
                           self.obs_dim, self.act_dim, source="online context")
        self.mask[:, :-1] = self.mask[:, 1:]
        self.mask[:, -1] = True
        mask = torch.from_numpy(self.mask.copy())  # end_episodes changes self.mask in place
        full = bool(self.mask[:, 0].all())  # left-padded: the oldest slot is real in every one
        self.calls += 1
        if not self.lag:
            self.tokens, self._z = self._calls.advance(self.tokens, row, mask, full)
            return
        if self._pending is not None:  # else z stays: an episode start's, or a refreshed one
            self._z = self._take_pending()
        call = self._calls.launch_advance(self.tokens, row, mask, full)
        self._pending = (call, self._episode.copy())

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        """Clear the windows of envs whose episode ended (their tokens are zeroed by the next
        step's update); their next z is the empty-window z."""
        done = np.asarray(done, bool)
        if done.any():
            self.mask[done] = False
            self._episode[done] += 1
            self._z[torch.from_numpy(done)] = self._empty_z

    def value(self) -> torch.Tensor:
        return self._z.clone()

    def settle(self) -> None:
        """Finish the call in flight (lag 1), so nothing uses the encoder after the rollout; its
        z, of the latest windows, becomes the current one."""
        if self._pending is not None:
            self._z = self._take_pending()

    def refresh(self) -> None:
        """Re-encode after the encoder's weights changed (finetune mode, each epoch). Prepared
        tokens stay valid: finetuning keeps the encoder's token statistics (its normaliser)."""
        self.settle()
        self._empty_z = self._encode_empty()
        self._z = self._encode()
        empty = torch.from_numpy(~self.mask.any(axis=1))
        self._z[empty] = self._empty_z


class ZTauContext(WindowView):
    """Context = [z, τ]: COSTAR's z with the task's τ itself beside it (``--tau-input``).

    z reads τ from the window's tokens through a contrastively trained encoder, which orders τ
    inside the τ range of its store but not beyond it (benchmarks/results/tau-extrapolation.md);
    τ in the clear is there for the policy to extrapolate as the baselines' does. Measured, it
    did not make COSTAR's cost follow τ (tau-behaviour-span-SwimmerVelocity.md): a variant.
    """

    def __init__(self, window: ZWindow, threshold: ThresholdContext) -> None:
        super().__init__(window)
        self.threshold = threshold
        self.dim = window.dim + threshold.dim

    def begin(self, thresholds: np.ndarray) -> None:
        super().begin(thresholds)
        self.threshold.begin(thresholds)

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        super().observe(obs, action, reward, next_obs, cost, threshold)
        self.threshold.observe(obs, action, reward, next_obs, cost, threshold)

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        super().end_episodes(done, thresholds)
        self.threshold.end_episodes(done, thresholds)

    def value(self) -> torch.Tensor:
        return torch.cat([self.window.value(), self.threshold.value()], dim=-1)


Context = WindowContext | OtherEnvZ | HeldZ | ThresholdContext | ZTauContext
