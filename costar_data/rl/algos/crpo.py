"""CRPO (Xu, Liang & Lan 2021): constraint-rectified policy optimisation, one constraint per task.

Every task id of the suite is its own constraint "recent episodic cost ≤ τ + η". Per sample, the
surrogate takes the reward advantage ``A_r`` if the sample's task is within that bound and the
negated cost advantage ``-A_c`` if it is not, so one natural-gradient step raises reward on the
tasks that have room and lowers cost on the tasks that violate: only a policy whose cost depends
on τ (through its input, τ or z) can satisfy every task. A task with no finished episode yet
takes the reward objective, as OmniSafe ``OnCRPO``'s first epoch does (``Jc`` is 0 there). With
one task this is OmniSafe's switch (``Jc <= cost_limit + distance`` → reward); the ``pooled``
ablation (``RLConfig.constraint``) feeds every task the mean excess over all tasks, which is the
rule a single pooled switch gives. ``RLConfig.crpo_step="cost-first"`` is the other ablation:
while any task violates, the step is on the violating tasks' cost alone (Xu et al.'s order, a
violated constraint before the reward), because in the mixed step the satisfied tasks' dense
reward gradient can carry the violating tasks along (``docs/ARCHITECTURE.md``).
``crpo_step="lagrangian"`` replaces the switch by a weight: every sample steps on
``(A_r − λ_k·A_c) / (1 + λ_k)`` with one multiplier per task, raised while the task's recent
cost exceeds its τ and lowered while it is below (OmniSafe ``TRPOLag``, per task), so no task
pushes reward alone while another pays for it, and a task near its τ keeps the weight on cost
that held it there. ``crpo_step="pid-lagrangian"`` takes the same step with multipliers from a
PID controller on each task's excess (OmniSafe ``TRPOPID``, per task), which damps the
oscillation of the plain multiplier. Critics are fitted by MSE after the policy step, as in
OmniSafe's ``NaturalPG._update``.

Scales: ``A_r`` is standardised and ``A_c`` only centred (OmniSafe's buffer). A step on one
objective alone is invariant to the advantage's scale (the step is normalised to the KL limit,
the line search compares signs); when samples mix both, ``A_c`` is divided by its standard
deviation (over the cost samples, or over the batch for the Lagrangian weight) so that neither
objective outweighs the other by its units.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from costar_data.rl.algos.batch import Batch
from costar_data.rl.algos.lagrange import Lagrange, PIDLagrange
from costar_data.rl.algos.natural_gradient import natural_gradient_step
from costar_data.rl.algos.value_fit import critic_optimizer, fit_critics, load_optimizer_state
from costar_data.rl.config import RLConfig
from costar_data.rl.episodes import mean_known
from costar_data.rl.networks import ActorCritic, GaussianActor


def surrogate_loss(actor: GaussianActor, batch: Batch, adv: torch.Tensor) -> torch.Tensor:
    """Importance-weighted policy-gradient loss ``-E[π/π_old · adv]`` (to be minimised)."""
    logp = GaussianActor.log_prob(actor(batch.x), batch.action)
    return -(torch.exp(logp - batch.logp) * adv).mean()


def violating_tasks(cost_excess: np.ndarray, distance: float) -> torch.Tensor:
    """Per task, whether it takes the cost step: recent mean(cost − τ) > η (NaN: no episode yet,
    reward step)."""
    excess = torch.as_tensor(np.asarray(cost_excess, np.float64))
    return torch.nan_to_num(excess, nan=-np.inf) > distance


def crpo_advantage(batch: Batch, cost_rows: torch.Tensor, cost_first: bool = False) -> torch.Tensor:
    """Per sample ``A_r`` where its task is within bound, else (``cost_rows``) ``-A_c``, scaled
    as the module says; with ``cost_first``, 0 instead of ``A_r`` while any sample is a cost row."""
    if not bool(cost_rows.any()):
        return batch.adv_r
    cost_adv = batch.adv_c[cost_rows]
    scale = cost_adv.std(unbiased=False) + 1e-8 if cost_adv.numel() > 1 else 1.0
    other = torch.zeros_like(batch.adv_r) if cost_first else batch.adv_r
    return torch.where(cost_rows, -batch.adv_c / scale, other)


def lagrangian_advantage(batch: Batch, multipliers: torch.Tensor) -> torch.Tensor:
    """Per sample ``(A_r − λ·A_c/std(A_c)) / (1 + λ)`` with its task's multiplier λ."""
    lam = batch.per_sample(multipliers)
    cost_adv = batch.adv_c / (batch.adv_c.std(unbiased=False) + 1e-8)
    return (batch.adv_r - lam * cost_adv) / (1.0 + lam)


def multipliers(cfg: RLConfig, num_tasks: int) -> Lagrange | PIDLagrange | None:
    """One multiplier per task for the Lagrangian steps (unbounded, as TRPOLag's and TRPOPID's
    with ``sum_norm``); None for the switching rules."""
    if cfg.crpo_step == "lagrangian":
        return Lagrange(cfg.crpo_lambda_init, cfg.crpo_lambda_lr, float("inf"), num_tasks)
    if cfg.crpo_step == "pid-lagrangian":
        return PIDLagrange(cfg.crpo_lambda_init, cfg.crpo_pid_kp, cfg.crpo_pid_ki,
                           cfg.crpo_pid_kd, cfg.crpo_pid_d_delay, cfg.crpo_pid_ema_alpha,
                           num_tasks)
    return None


class CRPO:
    """CRPO update on an ``ActorCritic``; the loop calls ``update`` once per epoch."""

    def __init__(self, ac: ActorCritic, cfg: RLConfig, seed: int = 0, num_tasks: int = 1) -> None:
        self.ac, self.cfg = ac, cfg
        self.lagrange = multipliers(cfg, num_tasks)
        self.critic_opt = critic_optimizer(ac, cfg.critic_lr, cfg.critic_norm_coef)
        self.generator = torch.Generator().manual_seed(seed)
        # samples stepped on reward / on cost, summed over epochs (OmniSafe's Misc/RewUpdate and
        # Misc/CostUpdate count epochs; with per-task decisions an epoch holds both; under
        # crpo_step="lagrangian" every sample weighs both and neither counter moves)
        self.reward_samples = 0
        self.cost_samples = 0

    def update(self, batch: Batch, cost_excess: np.ndarray) -> dict[str, float]:
        """One CRPO epoch: a natural-gradient step on the per-sample objectives, then the critics.

        Args:
            batch: the epoch's rollout; ``batch.task`` indexes ``cost_excess``.
            cost_excess: per task of the suite, the recent mean of (episode cost − its τ)
                (``RecentEpisodes.cost_excess``; NaN for a task with no finished episode).
        """
        cfg = self.cfg
        violating = violating_tasks(cost_excess, cfg.distance)
        cost_rows = batch.per_sample(violating)
        cost_first = cfg.crpo_step == "cost-first"
        on_cost = int(cost_rows.sum())
        if self.lagrange is not None:
            self.lagrange.update(cost_excess)
            adv = lagrangian_advantage(batch, self.lagrange.multiplier.detach())
        else:
            adv = crpo_advantage(batch, cost_rows, cost_first)
            self.cost_samples += on_cost
            self.reward_samples += 0 if cost_first and on_cost else len(batch) - on_cost
        step = natural_gradient_step(
            self.ac.actor, batch.x, lambda: surrogate_loss(self.ac.actor, batch, adv),
            cfg.target_kl, cfg.cg_iters, cfg.cg_damping,
            cfg.line_search_steps, cfg.line_search_decay, cfg.fvp_every,
        )
        stats = fit_critics(self.ac, self.critic_opt, batch, cfg.update_iters, cfg.batch_size,
                            cfg.max_grad_norm, self.generator)
        stats.update({
            "charts/cost_step_fraction": on_cost / max(len(batch), 1),
            "charts/violating_tasks": float(violating.sum()),
            "charts/cost_excess": mean_known(cost_excess),
            "losses/policy_before": step.loss_before,
            "losses/policy_after": step.loss_after,
            "losses/approx_kl": step.kl,
            "charts/step_accepted": float(step.accepted),
            "charts/backtracks": float(step.backtracks),
            "charts/policy_std": float(self.ac.actor.log_std.exp().mean().item()),
        })
        if self.lagrange is not None:
            stats["charts/lagrange_multiplier"] = float(self.lagrange.values.mean())
            stats["charts/lagrange_multiplier_max"] = float(self.lagrange.values.max())
        return stats

    def state_dict(self) -> dict[str, Any]:
        state = {"critic_opt": self.critic_opt.state_dict(),
                 "generator": self.generator.get_state(),
                 "reward_samples": self.reward_samples, "cost_samples": self.cost_samples}
        if self.lagrange is not None:
            state["lagrange"] = self.lagrange.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self.lagrange is not None:
            if "lagrange" not in state:
                raise ValueError("CRPO state: no Lagrange multipliers (the checkpoint was trained "
                                 "with another crpo_step)")
            self.lagrange.load_state_dict(state["lagrange"])
        load_optimizer_state(self.critic_opt, state["critic_opt"])
        self.generator.set_state(state["generator"])
        self.reward_samples, self.cost_samples = state["reward_samples"], state["cost_samples"]
