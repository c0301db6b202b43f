"""Safe RL on (s, context): CRPO (COSTAR, MCRPO), CUP (MCUP) and the online loop.

The context is z from the Safe Task Encoder for COSTAR, or the task's τ for the MCRPO/MCUP
baselines. ``loop.train`` is what ``costar-finetune`` (``cli``) runs, one epoch top to bottom:
``rollout`` acts in the envs and hands over a batch, ``algos`` updates the policy from it
(CRPO, CUP and their maths), ``finetune`` updates the encoder, and ``run`` writes the
checkpoint and logs. ``evaluation`` is ``costar-eval`` and the loop's evaluation curve;
``policy`` loads a trained run back (``costar-eval``, ``costar-collect --policy
checkpoint:PATH``). ``config``, ``networks`` and ``episodes`` (per-task recent episodic costs)
are what these parts share.

Names are imported lazily (PEP 562): the async vector env's worker processes import
``costar_data.rl.rollout.vec_env`` and must not pay for torch.
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Batch": "algos.batch",
    "RLConfig": "config",
    "CRPO": "algos.crpo",
    "CUP": "algos.cup",
    "Lagrange": "algos.cup",
    "gae": "algos.gae",
    "LoopConfig": "loop",
    "RunResult": "loop",
    "train": "loop",
    "StepInfo": "algos.natural_gradient",
    "natural_gradient_step": "algos.natural_gradient",
    "ActorCritic": "networks",
    "Critic": "networks",
    "GaussianActor": "networks",
    "RunningNorm": "networks",
    "TrainedPolicy": "policy",
    "CheckpointPolicy": "policy",
    "load_policy": "policy",
    "checkpoint_policy": "policy",
    "TaskResult": "evaluation.evaluate",
    "evaluate_task": "evaluation.evaluate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
