"""Every hyperparameter of the safe-RL algorithms, in one dataclass.

Defaults follow OmniSafe's on-policy configs (PKU-Alignment/omnisafe,
``omnisafe/configs/on-policy/OnCRPO.yaml`` and ``CUP.yaml``), cited per field. Two deliberate
departures, both because tasks here carry their own threshold τ instead of one ``cost_limit``:
each task id is its own constraint, judged by its own recent episodes' mean of (cost − τ)
(``constraint="task"``; ``"pooled"`` is the ablation that judges all tasks together), and there is
no ``cost_limit`` field.

OmniSafe's ``OnCRPO`` class derives from PPO although its config carries ``cg_iters`` and
``cg_damping``; CRPO here takes the natural-gradient (TRPO-style) step that Xu et al. 2021 and the
COSTAR paper describe, with those CG settings and the TRPO line-search defaults of OmniSafe's
``TRPO._search_step_size`` (15 steps, decay 0.8).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

CONSTRAINT_RULES = ("task", "pooled")
CRPO_STEPS = ("mixed", "cost-first", "lagrangian", "pid-lagrangian")


def option(default: Any, doc: str, choices: tuple[str, ...] | None = None) -> Any:
    """A dataclass field whose help text is both its documentation and its CLI help."""
    meta = {"help": doc, "choices": choices}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class RLConfig:
    """Hyperparameters shared by CRPO (COSTAR, MCRPO) and CUP (MCUP)."""

    # --- rollout / advantages -----------------------------------------------------------------
    steps_per_epoch: int = option(20000, "env steps (over all envs) per epoch; OnCRPO.yaml "
                                     "steps_per_epoch (CUP.yaml's update_cycle is 2048)")
    gamma: float = option(0.99, "reward discount; OnCRPO.yaml gamma")
    cost_gamma: float = option(0.99, "cost discount; OnCRPO.yaml cost_gamma")
    lam: float = option(0.95, "GAE λ for the reward advantage; OnCRPO.yaml lam")
    lam_c: float = option(0.95, "GAE λ for the cost advantage; OnCRPO.yaml lam_c")
    standardize_reward_adv: bool = option(True, "zero-mean unit-std reward advantages; "
                                            "OnCRPO.yaml standardized_rew_adv")
    center_cost_adv: bool = option(True, "zero-mean cost advantages, not rescaled (OmniSafe's "
                                     "buffer only centres A_c); OnCRPO.yaml "
                                     "standardized_cost_adv")
    obs_normalize: bool = option(True, "running mean/std normalisation of the network input "
                                   "concat(s, context); OnCRPO.yaml obs_normalize")

    # --- networks ------------------------------------------------------------------------------
    hidden_sizes: tuple[int, ...] = option((64, 64), "hidden layer widths of actor and critics; "
                                                 "OnCRPO.yaml model_cfgs.actor/critic")
    activation: str = option("tanh", "hidden activation; OnCRPO.yaml", ("tanh", "relu"))
    log_std_init: float = option(0.0, "initial state-independent log-std of the Gaussian actor "
                                  "(OmniSafe GaussianLearningActor starts at 0, std 1)")

    # --- critics -------------------------------------------------------------------------------
    critic_lr: float = option(1e-3, "Adam learning rate of both critics; OnCRPO.yaml critic.lr")
    update_iters: int = option(10, "passes over the epoch's data per critic update; "
                               "OnCRPO.yaml update_iters")
    batch_size: int = option(128, "minibatch size of the critic passes; OnCRPO.yaml batch_size")
    critic_norm_coef: float = option(0.001, "L2 penalty on critic weights; "
                                        "OnCRPO.yaml critic_norm_coef")
    max_grad_norm: float = option(40.0, "gradient-norm clip of every first-order step; "
                                    "OnCRPO.yaml max_grad_norm")

    # --- natural gradient (CRPO) ---------------------------------------------------------------
    target_kl: float = option(0.01, "KL limit of one policy step (trust region and line search; "
                                "CUP's early stop); OnCRPO.yaml / CUP.yaml target_kl")
    cg_iters: int = option(15, "conjugate-gradient iterations; OnCRPO.yaml cg_iters")
    cg_damping: float = option(0.1, "damping added to the Fisher-vector product; "
                                "OnCRPO.yaml cg_damping")
    fvp_every: int = option(1, "Fisher-vector products on every n-th sample of the epoch; "
                            "TRPO.yaml fvp_sample_freq (OmniSafe before 0.5 used 4)")
    line_search_steps: int = option(15, "backtracking steps before giving up; OmniSafe TRPO")
    line_search_decay: float = option(0.8, "step shrink factor per backtrack; OmniSafe TRPO")

    # --- constraint decisions (CRPO switch, CUP multipliers) -----------------------------------
    constraint: str = option("task", "task: each task id is its own constraint (CRPO picks the "
                             "objective per sample by its task's recent cost, CUP keeps one "
                             "multiplier per task); pooled: one decision from all tasks' "
                             "recent episodes (ablation)", CONSTRAINT_RULES)
    crpo_step: str = option("mixed", "mixed: a CRPO step raises A_r on the samples of tasks within "
                            "bound and lowers A_c on the violating tasks' samples together; "
                            "cost-first: while any task violates, the step is on the violating "
                            "tasks' cost alone (Xu et al.'s CRPO, a violated constraint first); "
                            "lagrangian: every sample on A_r − λ_task·A_c, one multiplier per "
                            "task (TRPO-Lagrangian per task; crpo_lambda_*); pid-lagrangian: the "
                            "same step with each multiplier set by a PID controller on its "
                            "task's excess (TRPO-PID-Lagrangian per task; crpo_pid_*)", CRPO_STEPS)
    distance: float = option(2.0, "η: a task takes the cost step when its recent mean(cost − τ) "
                              "> η; OnCRPO.yaml distance")
    task_cost_window: int = option(10, "recent episodes per task id behind its decision "
                                   "(constraint=task; ~4 epochs of one task's episodes with 8 "
                                   "tasks, 16 envs, 20k steps per epoch)")
    crpo_lambda_lr: float = option(0.35, "crpo_step=lagrangian: Adam learning rate of each "
                                   "task's multiplier: TRPOLag.yaml's 0.035 × 10, as a 1M-step run "
                                   "here has 50 epochs where OmniSafe's 10M have 500 (PointGoal "
                                   "pilot: 0.1 rose too slowly, 1.0 overshot)")
    crpo_lambda_init: float = option(0.001, "crpo_step=lagrangian: initial multiplier; "
                                     "TRPOLag.yaml lagrangian_multiplier_init (also the "
                                     "initial integral of pid-lagrangian)")
    crpo_pid_kp: float = option(0.1, "crpo_step=pid-lagrangian: gain on the EMA of the task's "
                                "excess (cost − τ); TRPOPID.yaml pid_kp")
    crpo_pid_ki: float = option(0.01, "crpo_step=pid-lagrangian: integral gain, the "
                                "multiplier's growth per epoch per unit of excess; "
                                "TRPOPID.yaml pid_ki")
    crpo_pid_kd: float = option(0.01, "crpo_step=pid-lagrangian: gain on the rise of the "
                                "excess's EMA over crpo_pid_d_delay epochs; TRPOPID.yaml pid_kd")
    crpo_pid_d_delay: int = option(10, "crpo_step=pid-lagrangian: epochs behind the derivative "
                                   "term; TRPOPID.yaml pid_d_delay")
    crpo_pid_ema_alpha: float = option(0.95, "crpo_step=pid-lagrangian: EMA factor of the "
                                       "proportional and derivative terms (0: no smoothing); "
                                       "TRPOPID.yaml pid_delta_p/d_ema_alpha")
    cost_window: int = option(50, "recent episodes of all tasks behind the pooled decision "
                              "(constraint=pooled); OmniSafe's Metrics/EpCost window_length")

    # --- CUP ------------------------------------------------------------------------------------
    actor_lr: float = option(3e-4, "Adam learning rate of the actor in both CUP stages; "
                               "CUP.yaml actor.lr")
    cup_update_iters: int = option(40, "passes per CUP stage (and critic passes under CUP); "
                                   "CUP.yaml update_iters")
    cup_batch_size: int = option(64, "minibatch size under CUP; CUP.yaml batch_size")
    clip: float = option(0.2, "PPO ratio clip of CUP's reward stage; CUP.yaml clip")
    cup_critic_lr: float = option(3e-4, "Adam learning rate of the critics under CUP; "
                                    "CUP.yaml critic.lr")
    linear_lr_decay: bool = option(True, "decay CUP's actor lr linearly to 0 over the run; "
                                     "CUP.yaml linear_lr_decay")
    lagrangian_init: float = option(0.001, "initial Lagrange multiplier; CUP.yaml "
                                       "lagrangian_multiplier_init")
    lambda_lr: float = option(0.035, "Adam learning rate of the multiplier; CUP.yaml lambda_lr")
    lagrangian_upper_bound: float = option(2.0, "multiplier clamp; CUP.yaml "
                                            "lagrangian_upper_bound")

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        checks = {
            "steps_per_epoch": self.steps_per_epoch > 0,
            "gamma": 0.0 < self.gamma <= 1.0,
            "cost_gamma": 0.0 < self.cost_gamma <= 1.0,
            "lam": 0.0 <= self.lam <= 1.0,
            "lam_c": 0.0 <= self.lam_c <= 1.0,
            "hidden_sizes": len(self.hidden_sizes) > 0 and min(self.hidden_sizes) > 0,
            "activation": self.activation in ("tanh", "relu"),
            "batch_size": self.batch_size > 0,
            "cup_batch_size": self.cup_batch_size > 0,
            "target_kl": self.target_kl > 0,
            "cg_iters": self.cg_iters > 0,
            "fvp_every": self.fvp_every > 0,
            "line_search_decay": 0.0 < self.line_search_decay < 1.0,
            "cost_window": self.cost_window > 0,
            "task_cost_window": self.task_cost_window > 0,
            "constraint": self.constraint in CONSTRAINT_RULES,
            "crpo_step": self.crpo_step in CRPO_STEPS,
            "crpo_lambda_lr": self.crpo_lambda_lr > 0,
            "crpo_lambda_init": self.crpo_lambda_init >= 0,
            "crpo_pid_kp": self.crpo_pid_kp >= 0,
            "crpo_pid_ki": self.crpo_pid_ki >= 0,
            "crpo_pid_kd": self.crpo_pid_kd >= 0,
            "crpo_pid_d_delay": self.crpo_pid_d_delay > 0,
            "crpo_pid_ema_alpha": 0.0 <= self.crpo_pid_ema_alpha < 1.0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            name = bad[0]
            raise ValueError(f"RLConfig.{name}={getattr(self, name)!r}: out of range "
                             f"({fields_help()[name]})")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RLConfig:
        """Inverse of ``to_dict``; unknown keys are an error naming the key."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"RLConfig: unknown field {unknown[0]!r}")
        return cls(**data)


def fields_help() -> dict[str, str]:
    """Field name → help text, for the CLI and error messages."""
    return {f.name: f.metadata["help"] for f in fields(RLConfig)}
