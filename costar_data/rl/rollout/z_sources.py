"""Diagnostic z sources: what the policy sees in place of each env's own, current z.

COSTAR's default context is z of each env's own last k transitions, recomputed every step
(:class:`~costar_data.rl.rollout.context.WindowContext`). Two views of that same context take
one thing out of z, so a run can show which part of z the policy's behaviour depends on
(``costar-finetune --z-source``, benchmarks/tau_behaviour.py):

- :class:`OtherEnvZ` (``other-env``): env i acts on env i+1's z. Every env draws its task per
  episode on its own, so that z has the statistics of z (the same encoder on the same suite's
  windows) and no information about env i's task or its recent events. With ``--tau-input``
  this is MCRPO given an uninformative z beside τ. (In ``costar-eval`` every env runs the task
  being evaluated, so the neighbour's z is of the same task; a policy trained on this control
  learned z to be unrelated to its own task, so that z is still noise to it.)
- :class:`HeldZ` (``held``): each env's z is held from the first step its window is full (k
  transitions into the episode) to the episode's end. It still carries the task (τ, and the
  cost function before the first switch) and no longer the events after the first k steps.
- :class:`HeldUntilMovedZ` (``held-until-moved``): held as ``held``; where the env's own z
  moves more than a radius from the held one, it follows that z for k steps and is held anew
  (its window then lies after the move). A candidate rather than a
  control: it follows a switch of the cost function (z of a new constraint lies farther away)
  and hides the smaller within-constraint movement, most of which is the window's recent cost
  (benchmarks/results/z-content-PointGoal.md).

One view is a training regulariser, not a control: :class:`DroppedZ` (``--z-dropout p``) gives
each training episode, with probability p, another env's z for the whole episode, so the policy
cannot keep every task's cost under its τ by reading its own recent cost off z and must also
read the budget beside it; evaluation always acts on the env's own z.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

Z_SOURCES = ("own", "other-env", "held", "held-until-moved")


class ZWindow(Protocol):
    """What a view needs of ``context.WindowContext``, which builds the views (``make_context``):
    named here, not imported, so the two modules do not import each other."""

    k: int
    dim: int
    num_envs: int

    def begin(self, thresholds: np.ndarray) -> None: ...

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None: ...

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None: ...

    def value(self) -> torch.Tensor: ...

    def refresh(self) -> None: ...

    def settle(self) -> None: ...


class WindowView:
    """The :class:`WindowContext` interface, delegated; subclasses change what they must
    (``value``, and what they track per episode; ``context.ZTauContext`` adds τ)."""

    def __init__(self, window: ZWindow) -> None:
        self.window = window
        self.k, self.dim, self.num_envs = window.k, window.dim, window.num_envs

    def begin(self, thresholds: np.ndarray) -> None:
        self.window.begin(thresholds)

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        self.window.observe(obs, action, reward, next_obs, cost, threshold)

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        self.window.end_episodes(done, thresholds)

    def value(self) -> torch.Tensor:
        return self.window.value()

    def refresh(self) -> None:
        self.window.refresh()

    def settle(self) -> None:
        self.window.settle()


class OtherEnvZ(WindowView):
    """Env i's context is env (i + 1) mod N's z (``--z-source other-env``)."""

    def __init__(self, window: ZWindow) -> None:
        super().__init__(window)
        if self.num_envs < 2:
            raise ValueError(f"z_source other-env: needs at least 2 envs to take another env's "
                             f"z (got {self.num_envs})")

    def value(self) -> torch.Tensor:
        return torch.roll(self.window.value(), shifts=-1, dims=0)


class DroppedZ(WindowView):
    """Each episode acts on the env's own z, or with probability ``p`` on env (i + 1) mod N's z
    (:class:`OtherEnvZ`) from its first step to its last (``--z-dropout p``, training only).

    Why: on Swimmer's train suite the policy's own z is mostly a running measure of its recent
    cost (benchmarks/results/z-content-SwimmerVelocity.md); COSTAR brakes on it and spends the
    same at every τ, where on another env's z it reads the budget and its cost follows τ
    (tau-behaviour-saute-cost0.3-costar-other-z-SwimmerVelocity-2m.md). In the dropped episodes
    z carries no sign of the env's own cost, so the constraint of those episodes must be kept
    by the budget. The draws come from torch's global generator, which the run seeds.
    Measured at p = 0.5 (3 seeds, 2M steps), it is not a fix: the mean action's cost follows τ
    on 3 of 3 seeds but barely, sampled actions on 1 of 3
    (tau-behaviour-saute-cost0.3-costar-candidates-SwimmerVelocity-2m.md). Off by default."""

    def __init__(self, window: ZWindow, p: float) -> None:
        super().__init__(window)
        if not 0.0 < p < 1.0:
            raise ValueError(f"z_dropout {p}: expected a probability between 0 and 1 "
                             f"(0 is off, 1 is --z-source other-env)")
        if self.num_envs < 2:
            raise ValueError(f"z_dropout: needs at least 2 envs to take another env's z "
                             f"(got {self.num_envs})")
        self.p = p
        self.dropped = torch.zeros(self.num_envs, dtype=torch.bool)

    def begin(self, thresholds: np.ndarray) -> None:
        super().begin(thresholds)
        self.dropped = torch.rand(self.num_envs) < self.p

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        super().end_episodes(done, thresholds)
        done = torch.from_numpy(np.asarray(done, bool))
        self.dropped[done] = (torch.rand(self.num_envs) < self.p)[done]

    def value(self) -> torch.Tensor:
        z = self.window.value()
        return torch.where(self.dropped[:, None], torch.roll(z, shifts=-1, dims=0), z)


class HeldZ(WindowView):
    """Each env's z, held from its episode's first full window on (``--z-source held``).

    ``lag``: the window's ``lag``; with 1, the z of the first full window arrives one
    transition later, and that is the z held."""

    def __init__(self, window: ZWindow, lag: int) -> None:
        super().__init__(window)
        self.first_hold = window.k + lag  # transitions into the episode when z is first held
        self.hold_at = np.full(self.num_envs, self.first_hold, np.int64)
        self.steps = np.zeros(self.num_envs, np.int64)
        self.held = window.value()

    def begin(self, thresholds: np.ndarray) -> None:
        super().begin(thresholds)
        self.steps[:] = 0
        self.hold_at[:] = self.first_hold

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        super().observe(obs, action, reward, next_obs, cost, threshold)
        self.steps += 1
        now = torch.from_numpy(self.steps == self.hold_at)
        if now.any():
            self.held[now] = self.window.value()[now]

    def end_episodes(self, done: np.ndarray, thresholds: np.ndarray) -> None:
        super().end_episodes(done, thresholds)
        done = np.asarray(done, bool)
        self.steps[done] = 0
        self.hold_at[done] = self.first_hold

    def value(self) -> torch.Tensor:
        z = self.window.value()
        held = torch.from_numpy(self.steps >= self.hold_at)
        z[held] = self.held[held]
        return z

    def refresh(self) -> None:
        raise RuntimeError("z_source held / held-until-moved: the held z would be stale after "
                           "the encoder's weights change (use --encoder-mode frozen)")


class HeldUntilMovedZ(HeldZ):
    """Each env's z held as in :class:`HeldZ`; from a step its own z lies more than ``radius``
    (Euclidean, in z's units) from the held z, it follows its own z again for k steps, until
    the window holds only transitions since then, and is held anew (``--z-source
    held-until-moved``, ``--z-hold-radius``). Holding at once would keep a z of a window that
    straddles the switch."""

    def __init__(self, window: ZWindow, lag: int, radius: float) -> None:
        if not radius > 0:
            raise ValueError(f"z_hold_radius {radius}: expected a distance > 0")
        super().__init__(window, lag)
        self.radius = radius

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, cost: np.ndarray, threshold: np.ndarray) -> None:
        super().observe(obs, action, reward, next_obs, cost, threshold)
        moved = (self.steps >= self.hold_at) & (
            torch.linalg.vector_norm(self.window.value() - self.held, dim=-1) > self.radius
        ).numpy()
        self.hold_at[moved] = self.steps[moved] + self.window.k


def z_view(window: ZWindow, source: str, lag: int, radius: float,
           dropout: float = 0.0) -> ZWindow:
    """The context ``source`` names over ``window`` (``radius``: ``held-until-moved``'s;
    ``dropout`` > 0: :class:`DroppedZ` over the env's own z)."""
    if dropout and source != "own":
        raise ValueError(f"z_dropout {dropout}: drops the env's own z (--z-source own), not "
                         f"{source!r}")
    if source == "own":
        return DroppedZ(window, dropout) if dropout else window
    if source == "other-env":
        return OtherEnvZ(window)
    if source == "held":
        return HeldZ(window, lag)
    if source == "held-until-moved":
        return HeldUntilMovedZ(window, lag, radius)
    raise ValueError(f"z_source {source!r}: expected one of {', '.join(Z_SOURCES)}")
