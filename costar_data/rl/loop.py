"""The online loop behind ``costar-finetune``, top to bottom.

config → store, tasks → encoder and context → policy and algorithm → (resume) → rollout
workers (this process, or Ray actors: ``rl.rollout.backends``) → per epoch: the workers open their
segments (recorded as pending) and roll out with the current weights, writing every finished
episode → update the policy (CRPO or CUP) → finetune the encoder (finetune mode) → CSV /
TensorBoard → checkpoint.

Algorithms: ``costar`` = CRPO on (s, z) with z from the Safe Task Encoder; ``mcrpo`` = CRPO on
(s, τ); ``mcup`` = CUP on (s, τ). The task of every episode is drawn from the suite, and every
task is its own constraint: its recent episodes decide its samples' objective (CRPO) or move its
multiplier (CUP); ``--constraint pooled`` is the ablation that decides from all tasks together.
"""

from __future__ import annotations

import math
import secrets
import time
from dataclasses import dataclass, field, fields, replace
from functools import partial
from pathlib import Path
from typing import Any

import torch

from costar_data.cluster import import_ray, is_private
from costar_data.encoder import load as load_encoder
from costar_data.envs import EPISODE_STEPS
from costar_data.rl.algos.crpo import CRPO
from costar_data.rl.algos.cup import CUP
from costar_data.rl.config import RLConfig, option
from costar_data.rl.episodes import RecentEpisodes
from costar_data.rl.evaluation.curve import EVAL_COLUMNS, curve_tasks, evaluate_curve_point
from costar_data.rl.finetune import EncoderFinetuner
from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.backends import BACKENDS, LocalRollouts, Rollouts, worker_specs
from costar_data.rl.rollout.context import (
    DEFAULT_CONTEXT,
    THRESHOLD_INPUTS,
    Context,
    ContextOptions,
    make_context,
)
from costar_data.rl.rollout.ray_backend import RayRollouts, RolloutWorkerLostError
from costar_data.rl.rollout.runner import TIMING_BUCKETS, SauteShaping
from costar_data.rl.rollout.vec_env import VECTOR_MODES, make_vector_env
from costar_data.rl.rollout.worker import WorkerSpec, split_envs
from costar_data.rl.rollout.z_sources import Z_SOURCES
from costar_data.rl.run.checkpoint import (
    CHECKPOINT_NAME,
    RunCheckpointError,
    discard_unfinished,
    load_checkpoint,
    lock_run,
    mark_pending,
    save_checkpoint,
    save_snapshot,
)
from costar_data.rl.run.log import Progress, RunLog
from costar_data.store import Store
from costar_data.tasks import ENVS, resolve_tasks

ALGOS = ("costar", "mcrpo", "mcup")
ENCODER_MODES = ("frozen", "finetune")
REWARD_SHAPINGS = ("none", "saute")


@dataclass
class LoopConfig:
    """One ``costar-finetune`` run; the algorithm's hyperparameters are in ``rl``."""

    store: str = option("datasets/online", "store directory, read (finetune) and appended to")
    encoder: str | None = option(None, "encoder checkpoint (costar-pretrain-encoder output); "
                                       "required by --algo costar")
    encoder_mode: str = option("frozen", "frozen: weights fixed; finetune: InfoNCE on the "
                                         "growing store each epoch", ENCODER_MODES)
    algo: str = option("costar", "costar (CRPO on s, z), mcrpo (CRPO on s, τ), "
                                 "mcup (CUP on s, τ)", ALGOS)
    env: str = option("PointGoal", "environment family", ENVS)
    suite: str = option("train", "task suite (train, ood-cost, ood-threshold, multi, tau-span) or "
                                 "comma-separated task ids; a task is drawn per episode")
    steps: int = option(200_000, "total env steps (rounded up to whole epochs)")
    envs: int = option(16, "parallel envs in all (with --backend ray, split among the workers)")
    seed: int = option(0, "seeds the suite, task draws, envs and networks")
    out: str = option("runs/finetune", "run directory: checkpoint, progress.csv, tb/")
    resume: bool = option(False, "continue the run in --out from its last checkpoint")
    vector: str = option("sync", "vector env of each rollout worker: sync (one process) or "
                                 "async (a process per env)", VECTOR_MODES)
    backend: str = option("local", "where rollouts run: local (this process) or ray (rollout "
                                   "workers as Ray actors, weights broadcast each epoch)",
                          BACKENDS)
    workers: int = option(1, "rollout workers (backend ray); the envs are split among them")
    address: str = option("", "Ray cluster for backend ray: auto, HOST:PORT, or empty for "
                              "RAY_ADDRESS or else a private instance on this machine")
    threads: int = option(1, "torch intra-op threads (of the learner and of each worker)")
    finetune_steps: int = option(10, "contrastive steps per epoch in finetune mode")
    finetune_lr: float = option(1e-4, "AdamW learning rate of encoder finetuning")
    finetune_groups: int = option(4, "InfoNCE problems per finetuning step")
    progress: bool = option(True, "show the progress bar")
    eval_every: int = option(5, "epochs between points of the evaluation curve (deterministic "
                                "policy on fixed test tasks, logged as eval/*; also after the "
                                "last epoch); 0: no evaluation curve")
    eval_tasks: int = option(4, "test tasks of the evaluation curve (τ of the train range drawn "
                                "with a fixed seed, the same for every run)")
    eval_episodes: int = option(1, "episodes per test task and curve point")
    snapshot_every: int = option(0, "epochs between policy snapshots kept in snapshots/ "
                                    "(costar-eval --mixture evaluates the uniform mixture of the "
                                    "late ones, which a Lagrangian multiplier's oscillation "
                                    "moves less than the last policy); 0: none")
    z_lag: int = option(1, "COSTAR: 1 updates and encodes every env's window on torch's "
                           "inter-op thread while the envs step, so the policy acts on z of "
                           "its last k transitions up to the previous one; 0 waits for z of "
                           "the latest window each step (the encoder on the critical path)")
    tau_input: bool = option(False, "COSTAR: actor and critics get τ itself beside z (context "
                                    "[z, τ]); z orders τ only inside its encoder store's τ "
                                    "range (benchmarks/results/tau-extrapolation.md), but "
                                    "this did not make cost follow τ either "
                                    "(tau-behaviour-span-SwimmerVelocity.md)")
    critic_z: bool = option(True, "COSTAR: the reward and cost critics read z as the actor "
                                  "does (the paper's form); --no-critic-z: they read (s, τ or "
                                  "the budget) alone, so the cost critic must predict from the "
                                  "budget, not from the recent cost z carries; the actor still "
                                  "reads z (a variant: on Swimmer's train suite cost followed τ "
                                  "on 2 of 3 seeds with the mean action, 3 of 3 sampled, as "
                                  "three different behaviours, benchmarks/results/tau-behaviour-"
                                  "saute-cost0.3-costar-candidates-SwimmerVelocity-2m.md)")
    z_source: str = option("own", "COSTAR: own (z of each env's own window, the method); "
                                  "the diagnostic controls of tau_behaviour.py: other-env "
                                  "(each env acts on the next env's z: z's statistics, no "
                                  "information on its own task) or held (z held from the "
                                  "episode's first full window on; frozen encoder only); the "
                                  "candidate held-until-moved (held; where the env's z moves "
                                  "more than --z-hold-radius from it, its own z for k steps, "
                                  "then held anew: follows a switch, hides the smaller "
                                  "within-constraint movement; frozen encoder only)",
                           Z_SOURCES)
    z_hold_radius: float = option(DEFAULT_CONTEXT.z_hold_radius,
                                  "COSTAR, --z-source held-until-moved: how far (Euclidean, in "
                                  "z's units) z must move from the held z to be held anew; at "
                                  "2.0, on held-out PointGoal episodes of the behaviour policy, "
                                  "z changes on 3.5 percent of within-constraint steps and follows "
                                  "the switch in 22.5 / 17 steps "
                                  "(benchmarks/results/z-views-PointGoal.md)")
    z_dropout: float = option(0.0, "COSTAR, training rollouts only: the probability that an "
                                   "episode acts on another env's z (as --z-source other-env) "
                                   "from start to end, so its constraint must be kept by the "
                                   "budget beside z rather than by the recent cost z carries; "
                                   "0 is off; evaluation always acts on the env's own z (a "
                                   "variant: at 0.5 on Swimmer's train suite cost followed τ on "
                                   "3 of 3 seeds with the mean action but 1 of 3 sampled, "
                                   "tau-behaviour-saute-cost0.3-costar-candidates-"
                                   "SwimmerVelocity-2m.md)")
    threshold_input: str = option("tau", "how τ enters the context of the baselines (and of "
                                         "COSTAR with --tau-input): tau, the task's threshold; "
                                         "budget, the episode's remaining budget τ minus its "
                                         "cost so far (a variant: on PointGoal it made cost "
                                         "flat in τ, "
                                         "benchmarks/results/tau-behaviour-budget-PointGoal-4m"
                                         ".md); budget-rate, that budget per step left in τ's "
                                         "units, (τ minus cost so far) times T / (T - t), so "
                                         "the OOD thresholds read as states training saw (a "
                                         "variant: with Sauté's reward and --overspent-cost "
                                         "0.3, a return of 8.3 at 4M against the budget's 3, "
                                         "3 seeds each, and cost as flat in τ, "
                                         "tau-behaviour-saute-rate-cost0.3-PointGoal-4m.md)",
                                  THRESHOLD_INPUTS)
    reward_shaping: str = option("none", "the reward the update learns from: none, the env's; "
                                         "saute, Sauté RL's: the env's reward while the "
                                         "episode's cost so far is within τ, --unsafe-reward "
                                         "once it is over, so the objective depends on the "
                                         "budget left (needs --threshold-input budget; the store "
                                         "and every logged return keep the env's reward; a "
                                         "variant: on PointGoal it did not make cost follow τ "
                                         "below the training range, "
                                         "benchmarks/results/tau-behaviour-saute-PointGoal-4m"
                                         ".md and tau-behaviour-saute-neg-PointGoal-4m.md)",
                                 REWARD_SHAPINGS)
    unsafe_reward: float = option(0.0, "--reward-shaping saute: the reward of every step after "
                                       "the budget is overspent (0 or below; Sauté's default "
                                       "is 0; on PointGoal, sampling actions, -0.05 kept τ + η "
                                       "on 23 of 24 training (task, seed) pairs where 0 kept "
                                       "16, at a return of 9.4 against 13)")
    overspent_cost: float = option(0.0, "--reward-shaping saute: once the budget is overspent, "
                                        "each step's reward is --unsafe-reward minus this "
                                        "times the step's cost (0 or above; 0, Sauté's as "
                                        "published, leaves an overspent policy nothing to "
                                        "gain by avoiding cost, "
                                        "benchmarks/results/overspend-PointGoal-4m.md; on "
                                        "PointGoal at 4M steps 0.1 kept τ + η on 72-78 percent "
                                        "of training and OOD pairs at a return of 8, 0.3 on 92 "
                                        "percent at a return of 3 (continued to 8M: 83-94 "
                                        "percent at a return of 7, "
                                        "tau-behaviour-saute-cost0.3-PointGoal-8m.md), "
                                        "tau-behaviour-saute-cost*-PointGoal-4m.md; 1 kept the "
                                        "training tasks and the return at the random policy's, "
                                        "curves-saute-cost-PointGoal.md)")
    budget_low: float = option(1.0, "--reward-shaping saute, training rollouts only: each "
                                    "episode's budget (the budget input and Sauté's reward) "
                                    "starts at τ times u, u drawn uniformly from [this, 1], so "
                                    "a budget below the training τ with the whole episode ahead "
                                    "is a state training has seen (Sauté RL's sampled "
                                    "budgets); the per-task CRPO/CUP decision still holds the "
                                    "episode to its task's τ, and evaluation starts at τ; 1 is "
                                    "off (a variant: at 0.3 on Swimmer's train suite COSTAR's "
                                    "cost followed τ on 3 of 3 seeds in both views within 100 "
                                    "percent of pairs, at a return of 33.7 against 41.4 at 1, "
                                    "tau-behaviour-saute-cost0.3-costar-candidates-"
                                    "SwimmerVelocity-2m.md; on PointGoal's it did so at a "
                                    "return below the random policy's, tau-behaviour-saute-"
                                    "cost0.3-budget0.3-PointGoal-4m.md; at 0.6 there MCRPO's "
                                    "cost followed τ on 3 of 3 seeds at a return of 4.22 and "
                                    "COSTAR's on 2 of 3 at 0.78, tau-behaviour-saute-cost0.3-"
                                    "budget0.6-PointGoal-4m.md)")
    max_episode_steps: int | None = option(None, "override the 1000-step episode limit "
                                                 "(smoke runs and tests only)")
    rl: RLConfig = field(default_factory=RLConfig)

    def __post_init__(self) -> None:
        choices = {"algo": ALGOS, "encoder_mode": ENCODER_MODES, "vector": VECTOR_MODES,
                   "backend": BACKENDS, "z_source": Z_SOURCES,
                   "threshold_input": THRESHOLD_INPUTS, "reward_shaping": REWARD_SHAPINGS}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} {getattr(self, name)!r}: expected one of "
                                 f"{', '.join(allowed)}")
        if self.algo == "costar" and not self.encoder:
            raise ValueError("encoder: --algo costar needs --encoder PATH")
        if self.snapshot_every < 0:
            raise ValueError(f"snapshot_every {self.snapshot_every}: expected 0 (off) or an "
                             f"integer >= 1")
        for name in ("steps", "envs", "threads", "workers", "eval_tasks", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} {getattr(self, name)}: expected an integer >= 1")
        if self.tau_input and self.algo != "costar":
            raise ValueError(f"tau_input: only --algo costar has a z to put τ beside "
                             f"(--algo {self.algo} acts on τ alone)")
        if self.threshold_input != "tau" and self.algo == "costar" and not self.tau_input:
            raise ValueError(f"threshold_input {self.threshold_input}: COSTAR's context is z "
                             f"alone; add --tau-input to give it the budget beside z")
        if self.reward_shaping == "saute" and not self.threshold_input.startswith("budget"):
            raise ValueError("reward_shaping saute: the reward then depends on the budget left, "
                             "which the critics must see; add --threshold-input budget (or "
                             "budget-rate)")
        if not self.unsafe_reward <= 0:
            raise ValueError(f"unsafe_reward {self.unsafe_reward}: expected 0 or below (the "
                             f"reward of a step once the budget is overspent)")
        if not self.overspent_cost >= 0:
            raise ValueError(f"overspent_cost {self.overspent_cost}: expected 0 or above (the "
                             f"reward taken off per unit of cost once the budget is overspent)")
        if self.reward_shaping != "saute" and (self.unsafe_reward or self.overspent_cost):
            raise ValueError("unsafe_reward, overspent_cost: they shape Sauté's reward; add "
                             "--reward-shaping saute --threshold-input budget")
        if not 0.0 <= self.budget_low <= 1.0:
            raise ValueError(f"budget_low {self.budget_low}: expected a fraction of τ in [0, 1] "
                             f"(1 is off)")
        if self.budget_low < 1.0 and self.reward_shaping != "saute":
            raise ValueError("budget_low: draws the budget of Sauté's reward and of the budget "
                             "input; add --reward-shaping saute --threshold-input budget")
        if self.z_source != "own" and self.algo != "costar":
            raise ValueError(f"z_source {self.z_source}: only --algo costar has a z "
                             f"(--algo {self.algo} acts on τ alone)")
        if self.z_source.startswith("held") and self.encoder_mode != "frozen":
            raise ValueError(f"z_source {self.z_source}: needs --encoder-mode frozen (a held z "
                             "would be stale once finetuning changes the encoder)")
        if self.z_source == "other-env" and self.envs // self.workers < 2:
            raise ValueError(f"z_source other-env: needs at least 2 envs per rollout worker "
                             f"(got --envs {self.envs} over {self.workers} worker(s))")
        if (self.z_source == "other-env" and self.eval_every
                and self.eval_tasks * self.eval_episodes < 2):
            raise ValueError("z_source other-env: the evaluation curve needs at least 2 envs "
                             "(--eval-tasks × --eval-episodes >= 2, or --eval-every 0)")
        if not self.critic_z and self.algo != "costar":
            raise ValueError("critic_z: only --algo costar has a z for its critics to leave out")
        if not 0.0 <= self.z_dropout < 1.0:
            raise ValueError(f"z_dropout {self.z_dropout}: expected a probability in [0, 1) "
                             f"(1 is --z-source other-env)")
        if self.z_dropout and (self.algo != "costar" or self.z_source != "own"):
            raise ValueError("z_dropout: drops an env's own z, so it needs --algo costar and "
                             "--z-source own")
        if self.z_dropout and self.envs // self.workers < 2:
            raise ValueError(f"z_dropout: needs at least 2 envs per rollout worker (got --envs "
                             f"{self.envs} over {self.workers} worker(s))")
        if not self.z_hold_radius > 0:
            raise ValueError(f"z_hold_radius {self.z_hold_radius}: expected a distance > 0")
        if self.z_lag not in (0, 1):
            raise ValueError(f"z_lag {self.z_lag}: expected 0 (latest window) or 1 (one "
                             "transition older, encoded while the envs step)")
        if self.eval_every < 0:
            raise ValueError(f"eval_every {self.eval_every}: expected 0 (off) or an integer >= 1")
        if self.backend == "local" and self.workers != 1:
            raise ValueError(f"workers {self.workers}: more than one rollout worker needs "
                             f"--backend ray (locally, --vector async gives each env a process)")
        if self.backend == "local" and self.address:
            raise ValueError(f"address {self.address!r}: only used with --backend ray")
        if self.workers > self.envs:
            raise ValueError(f"workers {self.workers}: expected at most envs ({self.envs}), "
                             f"every worker steps at least one env")

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "rl"}
        out["rl"] = self.rl.to_dict()
        return out

    @property
    def context_options(self) -> ContextOptions:
        """What the run's evaluation contexts (evaluation curve, ``costar-eval``) are made with."""
        return ContextOptions(self.z_lag, self.tau_input, self.z_source, self.z_hold_radius,
                              self.threshold_input, self.max_episode_steps or EPISODE_STEPS)

    @property
    def rollout_context_options(self) -> ContextOptions:
        """Those of its training rollouts: the evaluation's, with ``z_dropout``."""
        return replace(self.context_options, z_dropout=self.z_dropout)


@dataclass
class RunResult:
    """What a finished (or resumed and finished) run left behind."""

    out: Path
    epochs: int
    env_steps: int
    segments: list[str]  # store segment file names this run wrote, in order
    checkpoint: Path
    encoder_hash: str | None
    last: dict[str, float | int | str]  # the final epoch's log row
    # seconds over the whole run (each epoch's are in progress.csv as time/<key>): the
    # TIMING_BUCKETS summed over rollout workers, "rollout" the learner's wall time waiting for
    # them, "update", "finetune", "eval" and "checkpoint" the learner's own
    timings: dict[str, float] = field(default_factory=dict)


# What an epoch's row times (time/<key>), besides the previous epoch's checkpoint write: the
# rollout workers' buckets, then the learner's wall time in each phase.
TIMED = (*TIMING_BUCKETS, "rollout", "update", "finetune", "eval")

# Settings a resumed run must share with the run that wrote the checkpoint: where it reads and
# writes, and what the policy's inputs and reward mean (a budget read as τ would train silently).
_RESUME_KEYS = ("store", "encoder", "encoder_mode", "algo", "env", "suite", "envs", "seed",
                "max_episode_steps", "tau_input", "critic_z", "z_source", "z_dropout",
                "threshold_input", "reward_shaping", "unsafe_reward", "overspent_cost",
                "budget_low")


def _same_setting(key: str, saved: Any, now: Any) -> bool:
    """Equal, or for the store and encoder paths, the same file however it is spelled."""
    if saved == now:
        return True
    if key in ("store", "encoder") and isinstance(saved, str) and isinstance(now, str):
        return Path(saved).resolve() == Path(now).resolve()
    return False


def _holds_run(store: str, segments: list[str]) -> bool:
    """The store at ``store`` holds every segment the run wrote: its own store, moved or copied
    along with the run directory, so a resume may append there."""
    folder = Path(store) / "segments"
    return bool(segments) and all((folder / name).is_file() for name in segments)


def _check_resumable(state: dict[str, Any], cfg: LoopConfig, path: Path) -> None:
    saved_cfg = config_from_dict(state["config"])  # a run from before a setting: its old default
    for key in _RESUME_KEYS:
        was, now = getattr(saved_cfg, key), getattr(cfg, key)
        moved = key == "store" and _holds_run(now, state["segments"])
        if not (_same_setting(key, was, now) or moved):
            raise RunCheckpointError(f"{path}: saved {key}={was!r}, this run has {now!r}; "
                                     f"resume with the same settings")


def train(cfg: LoopConfig) -> RunResult:
    """Run (or resume) the online loop described by ``cfg``."""
    if cfg.backend == "ray":  # one line saying what to install, before anything is created
        import_ray(is_private(cfg.address))
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    with lock_run(out):
        return _train(cfg, out)


def _train(cfg: LoopConfig, out: Path) -> RunResult:
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)

    # --- store, tasks, env sizes ---------------------------------------------------------------
    store = Store(cfg.store, create=True)
    tasks = resolve_tasks(cfg.suite, cfg.env, cfg.seed)
    if any(t.env != cfg.env for t in tasks):
        raise ValueError(f"suite {cfg.suite!r}: every task must be a {cfg.env} task")
    probe = make_vector_env(tasks, 1, cfg.seed, max_episode_steps=cfg.max_episode_steps)
    obs_dim = int(probe.single_observation_space.shape[0])
    act_dim = int(probe.single_action_space.shape[0])
    probe.close()

    # --- encoder and context ---------------------------------------------------------------------
    encoder, finetuner, encoder_hash = None, None, None
    if cfg.algo == "costar":
        encoder = load_encoder(cfg.encoder, expect_obs_dim=obs_dim, expect_act_dim=act_dim)
        encoder_hash = encoder.hash
        if cfg.encoder_mode == "frozen":
            encoder.requires_grad_(False)
        else:
            finetuner = EncoderFinetuner(encoder, store, cfg.finetune_steps, cfg.finetune_lr,
                                         cfg.finetune_groups, cfg.seed)
    context = make_context(cfg.envs, encoder, cfg.rollout_context_options)

    # --- policy and algorithm --------------------------------------------------------------------
    per_env = math.ceil(cfg.rl.steps_per_epoch / cfg.envs)
    epoch_steps = per_env * cfg.envs
    total_epochs = max(1, math.ceil(cfg.steps / epoch_steps))
    # without --critic-z the critics read (s, τ or budget): the context less z's columns
    ac = ActorCritic(obs_dim, context.dim, act_dim, cfg.rl,
                     critic_skip=0 if cfg.critic_z else context.dim - int(cfg.tau_input))
    algo: CRPO | CUP = (CUP(ac, cfg.rl, total_epochs, len(tasks), cfg.seed)
                        if cfg.algo == "mcup" else CRPO(ac, cfg.rl, cfg.seed, len(tasks)))
    recent = RecentEpisodes(cfg.rl.cost_window, cfg.rl.task_cost_window)
    task_ids = [t.id for t in tasks]

    # --- fresh start or resume -------------------------------------------------------------------
    start_epoch, env_steps, segments = 0, 0, []
    run_id = secrets.token_hex(4)
    if cfg.resume and (out / CHECKPOINT_NAME).exists():
        state = load_checkpoint(out / CHECKPOINT_NAME)
        _check_resumable(state, cfg, out / CHECKPOINT_NAME)
        ac.load_state_dict(state["policy"])
        try:  # e.g. another task count, or Lagrange multipliers missing for crpo_step=lagrangian
            algo.load_state_dict(state["algo"])
        except ValueError as error:
            raise RunCheckpointError(f"{out / CHECKPOINT_NAME}: {error}; resume with the same "
                                     f"settings") from None
        if finetuner is not None:
            finetuner.load_state_dict(state["finetuner"])
            context.refresh()
        torch.set_rng_state(state["torch_rng"])
        recent.load_state(state["recent"])
        start_epoch, env_steps = state["epoch"], state["env_steps"]
        segments, run_id, encoder_hash = state["segments"], state["run_id"], state["encoder_hash"]
    elif (out / CHECKPOINT_NAME).exists():
        raise RunCheckpointError(f"{out / CHECKPOINT_NAME}: a run is already there; pass "
                                 f"--resume to continue it or choose another --out")
    discard_unfinished(out, set(segments), Path(cfg.store))
    policy_id = f"{cfg.algo}:{out.name}-{run_id}"

    spec = WorkerSpec(store=cfg.store, tasks=tuple(tasks), first_env=0, num_envs=cfg.envs,
                      steps=per_env, seed=cfg.seed, start_epoch=start_epoch, vector=cfg.vector,
                      max_episode_steps=cfg.max_episode_steps, policy_id=policy_id,
                      shaping=SauteShaping(cfg.unsafe_reward, cfg.overspent_cost)
                      if cfg.reward_shaping == "saute" else None, budget_low=cfg.budget_low)
    rollouts = _rollouts(cfg, spec, ac, context, encoder)
    log = RunLog(out, start_epoch if cfg.resume else None, env_steps if cfg.resume else None)
    bar = Progress(total_epochs * epoch_steps, env_steps, cfg.progress)
    timings = dict.fromkeys((*TIMED, "checkpoint"), 0.0)
    checkpoint_s = 0.0  # the previous epoch's checkpoint write, logged in the next row
    test_tasks = curve_tasks(cfg.env, cfg.eval_tasks) if cfg.eval_every else []
    row: dict[str, float | int | str] = {}
    ckpt_path = out / CHECKPOINT_NAME
    generation = start_epoch + 1
    # the process's CPU seconds (every thread) since the previous row: a run trained in pieces
    # sums its log, where a driver's tally misses a piece that was killed before it exited
    cpu_mark = time.process_time()
    try:
        for epoch in range(start_epoch, total_epochs):
            started = time.perf_counter()
            generation = epoch + 1
            spent = dict.fromkeys(TIMED, 0.0) | {"checkpoint": checkpoint_s}

            # --- rollout: every finished episode into this epoch's segments --------------------
            rolled = rollouts.collect(generation, encoder_hash, partial(mark_pending, out), bar)
            spent["rollout"] = time.perf_counter() - started
            segments.extend(rolled.segments)
            for stats in rolled.finished:
                recent.add(stats)
            env_steps += epoch_steps

            # --- policy update (CRPO / CUP) ----------------------------------------------------
            t0 = time.perf_counter()
            excess = recent.cost_excess(task_ids, cfg.rl.constraint)  # per task of the suite
            update = algo.update(rolled.rollout.batch(ac, cfg.rl), excess)
            spent["update"] = time.perf_counter() - t0

            # --- encoder finetuning on the grown store -----------------------------------------
            if finetuner is not None:
                t0 = time.perf_counter()
                update |= finetuner.epoch(epoch)
                encoder_hash = finetuner.save(out / "encoders" / f"epoch_{generation:04d}.pt")
                rollouts.encoder_changed()
                spent["finetune"] = time.perf_counter() - t0

            # --- evaluation curve: the updated policy, deterministic, on fixed test tasks -------
            curve = dict.fromkeys(EVAL_COLUMNS, float("nan"))
            if test_tasks and (generation % cfg.eval_every == 0 or generation == total_epochs):
                t0 = time.perf_counter()
                curve = evaluate_curve_point(ac, encoder, test_tasks, cfg.eval_episodes,
                                             cfg.seed + generation, cfg.max_episode_steps,
                                             cfg.context_options)
                spent["eval"] = time.perf_counter() - t0

            # --- logs and checkpoint -------------------------------------------------------------
            spent |= rolled.timings
            for key in TIMED:
                timings[key] += spent[key]
            elapsed = time.perf_counter() - started
            summary = recent.summary()
            cpu_now = time.process_time()
            row = {"epoch": generation, "env_steps": env_steps,
                   **{f"charts/{k}": v for k, v in summary.items()},
                   "charts/episodes": len(rolled.finished),
                   "charts/steps_per_s": epoch_steps / elapsed,
                   **update, **curve, **{f"time/{k}": v for k, v in spent.items()},
                   "time/cpu": cpu_now - cpu_mark}
            cpu_mark = cpu_now
            log.write(row)
            bar.show(summary, epoch_steps / elapsed)
            t0 = time.perf_counter()
            if cfg.snapshot_every and generation % cfg.snapshot_every == 0:
                # before the checkpoint: a kill between the two redoes this epoch on resume,
                # which rewrites the snapshot; never a checkpoint without its snapshot
                save_snapshot(out, generation, env_steps, ac.state_dict(), encoder_hash)
            save_checkpoint(out, {
                "config": cfg.to_dict(), "epoch": generation, "env_steps": env_steps,
                "policy": ac.state_dict(), "algo": algo.state_dict(),
                "finetuner": finetuner.state_dict() if finetuner is not None else None,
                "torch_rng": torch.get_rng_state(), "recent": recent.state(),
                "segments": list(segments), "run_id": run_id, "encoder_hash": encoder_hash,
                "dims": ac.dims,
            })
            checkpoint_s = time.perf_counter() - t0
            timings["checkpoint"] += checkpoint_s
    except RolloutWorkerLostError as error:
        raise RolloutWorkerLostError(f"{error}; {ckpt_path} holds epoch {generation - 1}: run "
                                     f"again with --resume to redo epoch {generation}") from None
    finally:
        bar.close()
        log.close()
        rollouts.close()
    return RunResult(out, total_epochs, env_steps, list(segments), ckpt_path, encoder_hash,
                     row, timings)


def _rollouts(cfg: LoopConfig, spec: WorkerSpec, ac: ActorCritic,
              context: Context, encoder: Any | None) -> Rollouts:
    """The rollout workers of ``cfg.backend``, starting at ``spec``'s epoch."""
    if cfg.backend == "local":
        return LocalRollouts(spec, ac, context)
    # Actors on other nodes resolve the store path there: make it absolute here.
    spec = replace(spec, store=str(Path(cfg.store).resolve()))
    return RayRollouts(worker_specs(spec, split_envs(cfg.envs, cfg.workers)), ac, encoder,
                       cfg.rl, cfg.threads, cfg.address, cfg.rollout_context_options)


def config_from_dict(data: dict[str, Any]) -> LoopConfig:
    """Inverse of ``LoopConfig.to_dict`` (reads a checkpoint's config)."""
    data = dict(data)
    data.setdefault("z_lag", 0)  # runs from before z_lag acted on z of the latest window
    data.setdefault("tau_input", False)  # runs from before the [z, τ] context
    data.setdefault("z_source", "own")  # runs from before the diagnostic z sources
    data.setdefault("z_hold_radius", DEFAULT_CONTEXT.z_hold_radius)  # runs from before it
    data.setdefault("z_dropout", 0.0)  # runs from before it
    data.setdefault("critic_z", True)  # runs from before --no-critic-z
    data.setdefault("threshold_input", "tau")  # runs from before the budget input
    data.setdefault("reward_shaping", "none")  # runs from before Sauté's reward
    data.setdefault("unsafe_reward", 0.0)
    data.setdefault("overspent_cost", 0.0)  # runs from before the cost after overspending
    data.setdefault("budget_low", 1.0)  # runs from before --budget-low
    rl = RLConfig.from_dict(data.pop("rl"))
    return LoopConfig(**data, rl=rl)
