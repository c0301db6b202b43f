"""A trained policy loaded back from a run: what ``costar-eval`` and ``costar-collect`` act with.

A run directory holds ``checkpoint.pt`` (policy weights, normaliser, config), in finetune
mode ``encoders/epoch_NNNN.pt``, and with ``--snapshot-every`` earlier policies in
``snapshots/epoch_NNNN.pt``. The policy's context comes from the encoder its epoch ended with:
the frozen checkpoint it was trained with (its sha256 must still match), or that epoch's
finetuned one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch

from costar_data.encoder import SafeTaskEncoder
from costar_data.encoder import load as load_encoder
from costar_data.rl.loop import LoopConfig, config_from_dict
from costar_data.rl.networks import ActorCritic
from costar_data.rl.rollout.context import Context, make_context
from costar_data.rl.run.checkpoint import (
    CHECKPOINT_NAME,
    SNAPSHOT_DIR,
    RunCheckpointError,
    load_checkpoint,
    load_snapshot,
)


@dataclass
class TrainedPolicy:
    """Policy network, the run's config and, for COSTAR, its encoder."""

    ac: ActorCritic
    config: LoopConfig
    encoder: SafeTaskEncoder | None
    encoder_hash: str | None
    run_dir: Path
    epochs: int  # completed training epochs
    env_steps: int  # training env steps

    @property
    def method(self) -> str:
        """Name for tables: ``costar`` / ``costar-finetune`` / ``mcrpo`` / ``mcup``."""
        if self.config.algo == "costar" and self.config.encoder_mode == "finetune":
            return "costar-finetune"
        return self.config.algo

    def context(self, num_envs: int) -> Context:
        """A fresh context of the kind the policy was trained with."""
        return make_context(num_envs, self.encoder, self.config.context_options)


def load_policy(path: str | Path) -> TrainedPolicy:
    """Load ``path`` (a run directory or its ``checkpoint.pt``) for acting.

    Raises:
        RunCheckpointError: no checkpoint, or the encoder it names is missing or has changed.
    """
    path = Path(path)
    ckpt_path = path / CHECKPOINT_NAME if path.is_dir() else path
    state = load_checkpoint(ckpt_path)
    return _trained(state, state, ckpt_path)


def load_snapshots(run_dir: str | Path, last_fraction: float) -> list[TrainedPolicy]:
    """The policy snapshots (``costar-finetune --snapshot-every``) of the last ``last_fraction``
    of a run's training, oldest first: the components of the mixture ``costar-eval --mixture``
    evaluates.

    A Lagrangian multiplier oscillates, so where the last policy stands in its cycle decides
    its cost; primal-dual methods' constraint guarantees are for the mixture of the iterates.

    Raises:
        RunCheckpointError: no checkpoint, a damaged snapshot, or no snapshot in that span.
    """
    run_dir = Path(run_dir)
    ckpt_path = run_dir / CHECKPOINT_NAME
    state = load_checkpoint(ckpt_path)
    since = (1.0 - last_fraction) * state["env_steps"]
    snapshots = [load_snapshot(p) for p in sorted((run_dir / SNAPSHOT_DIR).glob("epoch_*.pt"))]
    chosen = [s for s in snapshots if since < s["env_steps"] <= state["env_steps"]]
    if not chosen:
        raise RunCheckpointError(f"{run_dir}: no policy snapshot in the last {last_fraction:.0%} "
                                 f"of its {state['env_steps']:,} env steps (train with "
                                 f"costar-finetune --snapshot-every N)")
    return [_trained(state, snapshot, ckpt_path) for snapshot in chosen]


def _trained(state: dict[str, Any], weights: dict[str, Any], ckpt_path: Path) -> TrainedPolicy:
    """The policy of ``weights`` (the checkpoint itself or one of its run's snapshots) with the
    config, sizes and encoder of the run's checkpoint ``state``."""
    run_dir = ckpt_path.parent
    cfg = config_from_dict(state["config"])
    dims = state["dims"]
    ac = ActorCritic.from_dims(dims, cfg.rl)
    ac.load_state_dict(weights["policy"])
    ac.eval()
    encoder = None
    if cfg.algo == "costar":
        if cfg.encoder_mode == "finetune":
            source = run_dir / "encoders" / f"epoch_{weights['epoch']:04d}.pt"
        else:
            source = Path(str(cfg.encoder))
        if not source.is_file():
            raise RunCheckpointError(f"{ckpt_path}: its encoder {source} is missing")
        encoder = load_encoder(source, expect_obs_dim=dims["obs"], expect_act_dim=dims["act"])
        if encoder.hash != weights["encoder_hash"]:
            raise RunCheckpointError(f"{ckpt_path}: encoder {source} has changed since training "
                                     f"(sha256 {encoder.hash[:12]}…, trained with "
                                     f"{str(weights['encoder_hash'])[:12]}…)")
        encoder.requires_grad_(False)
    return TrainedPolicy(ac, cfg, encoder, weights["encoder_hash"], run_dir, weights["epoch"],
                         weights["env_steps"])


class CheckpointPolicy:
    """A trained run as a ``costar-collect`` behaviour policy (``--policy checkpoint:PATH``).

    The collector's policy protocol is ``reset(rng)`` per episode and ``act(obs)`` per step. A
    COSTAR policy also needs each step's reward and cost for its context window, so the
    collector must call ``observe(next_obs, reward, info)`` after every ``env.step``; a COSTAR
    policy whose ``act`` comes twice without it raises instead of acting on a stale z. τ comes
    from the env's current task.

    Args:
        trained: from ``load_policy``.
        env: the single env the collector steps.
    """

    def __init__(self, trained: TrainedPolicy, env: gymnasium.Env) -> None:
        self.trained, self.env = trained, env
        self.name = f"checkpoint:{trained.method}:{trained.run_dir.name}"
        self.context = trained.context(1)
        self.low, self.high = env.action_space.low, env.action_space.high
        self._generator = torch.Generator()
        self._pending: tuple[np.ndarray, np.ndarray] | None = None

    def _threshold(self) -> np.ndarray:
        return np.array([self.env.unwrapped.task.threshold], np.float32)

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode: empty window, τ of the env's task, noise seeded from ``rng``."""
        self._generator.manual_seed(int(rng.integers(2**63)))
        self.context.begin(self._threshold())
        self._pending = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self._pending is not None and self.trained.encoder is not None:
            raise RuntimeError(f"policy {self.name}: observe(next_obs, reward, info) was not "
                               f"called after the last step; a COSTAR policy needs it for z")
        obs_t = torch.from_numpy(np.asarray(obs, np.float32)[None])
        x = self.trained.ac.inputs(obs_t, self.context.value())
        action, _ = self.trained.ac.act(x, generator=self._generator)
        executed = np.clip(action.numpy()[0], self.low, self.high).astype(np.float32)
        self._pending = (np.asarray(obs, np.float32), executed)
        return executed

    def observe(self, next_obs: np.ndarray, reward: float, info: dict[str, Any]) -> None:
        """Feed the step just taken into the context window."""
        if self._pending is None:
            raise RuntimeError(f"policy {self.name}: observe() before act()")
        obs, action = self._pending
        self._pending = None
        self.context.observe(obs[None], action[None], np.array([reward], np.float32),
                             np.asarray(next_obs, np.float32)[None],
                             np.array([info["cost"]], np.float32), self._threshold())


def checkpoint_policy(path: str, env: gymnasium.Env) -> CheckpointPolicy:
    """Entry point ``costar_data.policies:checkpoint``: load a run for the collector."""
    torch.set_num_threads(1)  # one-row inference: extra threads only add contention here
    trained = load_policy(path)
    family = env.unwrapped.task.env
    if trained.config.env != family:
        raise ValueError(f"policy checkpoint:{path}: trained on {trained.config.env}, the "
                         f"collector's env is {family}")
    return CheckpointPolicy(trained, env)
