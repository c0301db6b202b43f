"""CUP (Yang et al. 2022, "Constrained Update Projection"), as OmniSafe's ``CUP`` does it.

Per epoch: (1) every task's Lagrange multiplier λ_k takes an Adam step on ``-λ_k·(Jc_k − τ_k)``
and is clamped to ``[0, lagrangian_upper_bound]``; (2) a PPO stage improves reward (clipped
surrogate, critics fitted in the same minibatches, early stop when KL > target_kl); (3) the
projection stage pulls the policy back towards each sample's constraint, minimising
``λ_task · (1 − γλ_GAE)/(1 − γ) · π/π_old · A_c + KL(π || π_after_stage_2)`` with its own KL early
stop. Each task id is its own constraint: ``Jc_k − τ_k`` is that task's recent mean of
(cost − τ), and a task with no finished episode keeps its multiplier. The ``pooled`` ablation
gives every task the same excess, so all multipliers move as the single one of a pooled rule.
KLs are summed over action dims and averaged over samples, as OmniSafe's ``PolicyGradient`` and
``CUP`` compute them; ``A_c`` is only centred, as OmniSafe's buffer leaves it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.distributions import Normal, kl_divergence

from costar_data.rl.algos.batch import Batch
from costar_data.rl.algos.crpo import violating_tasks
from costar_data.rl.algos.lagrange import Lagrange
from costar_data.rl.algos.value_fit import (
    clip_per_module,
    critic_losses,
    load_optimizer_state,
    parameter_groups,
)
from costar_data.rl.config import RLConfig
from costar_data.rl.episodes import mean_known
from costar_data.rl.networks import ActorCritic, GaussianActor


def joint_kl(old: Normal, new: Normal) -> torch.Tensor:
    """Mean over samples of KL(old || new) of the joint action distribution (summed over dims)."""
    return kl_divergence(old, new).sum(-1).mean()


class CUP:
    """CUP update on an ``ActorCritic``; the loop calls ``update`` once per epoch.

    Args:
        ac: the policy.
        cfg: hyperparameters (``actor_lr``, ``cup_*``, ``clip``, the Lagrange fields).
        total_epochs: the run's length, for the linear actor-lr decay.
        num_tasks: constraints (tasks of the suite), one multiplier each.
        seed: seeds minibatch shuffling.
    """

    def __init__(self, ac: ActorCritic, cfg: RLConfig, total_epochs: int, num_tasks: int = 1,
                 seed: int = 0) -> None:
        self.ac, self.cfg = ac, cfg
        self.total_epochs = max(int(total_epochs), 1)
        self.epoch = 0
        # One Adam for actor and critics (per-parameter state, so the same as OmniSafe's two):
        # a stage-1 minibatch is then one backward and one step; critics get the coupled L2
        # penalty as weight decay and Adam is ``fused``, as ``value_fit.critic_optimizer`` does.
        self.optimizer = torch.optim.Adam([
            {"params": list(ac.actor.parameters()), "lr": cfg.actor_lr, "weight_decay": 0.0},
            {"params": [*ac.reward_critic.parameters(), *ac.cost_critic.parameters()],
             "lr": cfg.cup_critic_lr, "weight_decay": 2.0 * cfg.critic_norm_coef},
        ], fused=True)
        self._params = parameter_groups(ac.actor, ac.reward_critic, ac.cost_critic)
        self.lagrange = Lagrange(cfg.lagrangian_init, cfg.lambda_lr, cfg.lagrangian_upper_bound,
                                 num_tasks)
        self.generator = torch.Generator().manual_seed(seed)

    def _step(self, loss: torch.Tensor) -> None:
        """Adam on every parameter that ``loss`` reaches, each module's gradient clipped to
        ``max_grad_norm`` on its own (Adam skips parameters without a gradient)."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_per_module(self._params, self.cfg.max_grad_norm)
        self.optimizer.step()

    def _ppo_loss(self, mb: Batch) -> torch.Tensor:
        ratio = torch.exp(GaussianActor.log_prob(self.ac.actor(mb.x), mb.action) - mb.logp)
        clipped = ratio.clamp(1.0 - self.cfg.clip, 1.0 + self.cfg.clip)
        return -torch.min(ratio * mb.adv_r, clipped * mb.adv_r).mean()

    def _weighted_cost_advantage(self, batch: Batch) -> torch.Tensor:
        """``λ_task · (1 − γλ_GAE)/(1 − γ) · A_c`` per sample: fixed for the whole projection
        stage, so it is computed once rather than in every minibatch step."""
        cfg = self.cfg
        coef = (1.0 - cfg.gamma * cfg.lam) / (1.0 - cfg.gamma)
        return batch.per_sample(self.lagrange.multiplier.detach()) * coef * batch.adv_c

    def _projection_loss(self, mb: Batch, ref: Normal,
                         weighted_adv_c: torch.Tensor) -> torch.Tensor:
        dist = self.ac.actor(mb.x)
        ratio = torch.exp(GaussianActor.log_prob(dist, mb.action) - mb.logp)
        kl = kl_divergence(dist, ref).sum(-1)
        return (ratio * weighted_adv_c + kl).mean()

    def update(self, batch: Batch, cost_excess: np.ndarray) -> dict[str, float]:
        """One CUP epoch.

        Args:
            batch: the epoch's rollout; ``batch.task`` indexes ``cost_excess``.
            cost_excess: per task of the suite, the recent mean of (episode cost − its τ)
                (``RecentEpisodes.cost_excess``; NaN for a task with no finished episode).
        """
        cfg = self.cfg
        lr = cfg.actor_lr * (1.0 - self.epoch / self.total_epochs) if cfg.linear_lr_decay \
            else cfg.actor_lr
        self.optimizer.param_groups[0]["lr"] = lr
        self.lagrange.update(cost_excess)
        with torch.no_grad():
            rollout_dist = self.ac.actor(batch.x)
            rollout_dist = Normal(rollout_dist.loc.clone(), rollout_dist.scale.clone())

        # Stage 1: PPO on reward, critics in the same minibatches (OmniSafe PolicyGradient;
        # their parameters are disjoint, so one backward of the summed losses is both steps).
        ppo_iters, mse = 0, torch.zeros(2)
        for _ in range(cfg.cup_update_iters):
            ppo_iters += 1
            for mb in batch.minibatches(cfg.cup_batch_size, self.generator):
                mse = critic_losses(self.ac, mb.x, mb.target_r, mb.target_c)
                self._step(mse.sum() + self._ppo_loss(mb))
            with torch.no_grad():
                kl_ppo = float(joint_kl(rollout_dist, self.ac.actor(batch.x)).item())
            if kl_ppo > cfg.target_kl:
                break

        # Stage 2: project back towards the constraint, staying close to the stage-1 policy.
        with torch.no_grad():
            ref = self.ac.actor(batch.x)
            ref_loc, ref_scale = ref.loc.clone(), ref.scale.clone()
        weighted_adv_c = self._weighted_cost_advantage(batch)
        proj_iters = 0
        for _ in range(cfg.cup_update_iters):
            proj_iters += 1
            shuffled, (loc, scale, weighted) = batch.shuffled(self.generator, ref_loc, ref_scale,
                                                              weighted_adv_c)
            for start, stop in batch.spans(cfg.cup_batch_size):
                mb_ref = Normal(loc[start:stop], scale[start:stop])
                self._step(self._projection_loss(shuffled.view(start, stop), mb_ref,
                                                 weighted[start:stop]))
            with torch.no_grad():
                kl_proj = float(joint_kl(Normal(ref_loc, ref_scale),
                                        self.ac.actor(batch.x)).item())
            if kl_proj > cfg.target_kl:
                break
        self.epoch += 1
        with torch.no_grad():
            kl_total = float(joint_kl(rollout_dist, self.ac.actor(batch.x)).item())
        return {
            "charts/lagrange_multiplier": float(self.lagrange.values.mean()),
            "charts/lagrange_multiplier_max": float(self.lagrange.values.max()),
            "charts/cost_excess": mean_known(cost_excess),
            "charts/violating_tasks": float(violating_tasks(cost_excess, cfg.distance).sum()),
            "charts/ppo_iters": float(ppo_iters),
            "charts/projection_iters": float(proj_iters),
            "charts/actor_lr": lr,
            "charts/policy_std": float(self.ac.actor.log_std.exp().mean().item()),
            "losses/approx_kl": kl_total,
            "losses/value_reward": float(mse[0].detach()),
            "losses/value_cost": float(mse[1].detach()),
        }

    def state_dict(self) -> dict[str, Any]:
        lagrange = self.lagrange.state_dict()
        return {"optimizer": self.optimizer.state_dict(),
                "lagrange": lagrange["multiplier"], "lagrange_opt": lagrange["optimizer"],
                "generator": self.generator.get_state(), "epoch": self.epoch}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_optimizer_state(self.optimizer, state["optimizer"])
        self.lagrange.load_state_dict({"multiplier": state["lagrange"],
                                       "optimizer": state["lagrange_opt"]})
        self.generator.set_state(state["generator"])
        self.epoch = state["epoch"]
