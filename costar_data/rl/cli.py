"""``costar-finetune``: the online loop from the command line.

Flags are generated from ``LoopConfig`` and ``RLConfig`` (help texts included), so the CLI and
the library cannot drift apart. Example::

    costar-finetune --store datasets/example --encoder runs/encoder/encoder.pt \\
        --algo costar --env PointGoal --suite train --steps 200000 --envs 16 --out runs/costar

Everything the command line names (suite, encoder and its sizes, ``--out``, a run already there)
is checked before anything is created. Run again with the same settings, a finished run is
reused: one line says so and nothing is trained or appended to the store. Exit status: 0 done
or reused, 1 bad data, settings or a failed run, 2 a bad command line, 130 Ctrl-C (the
checkpoint keeps the last finished epoch; ``--resume`` continues from it).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import MISSING, Field, fields
from pathlib import Path
from typing import Any

import gymnasium

from costar_data.encoder import EncoderError
from costar_data.encoder import load as load_encoder
from costar_data.envs import env_id
from costar_data.rl.config import RLConfig
from costar_data.rl.loop import LoopConfig, train
from costar_data.rl.run.checkpoint import CHECKPOINT_NAME, RunCheckpointError, load_checkpoint
from costar_data.store import StoreError
from costar_data.tasks import SUITES, TaskSpec, resolve_tasks

PROG = "costar-finetune"
# Settings that do not change what a run computes: a finished run is reused across them.
_HOW_IT_RUNS = ("resume", "progress", "threads", "vector", "backend", "workers", "address",
                "snapshot_every")

_SCALARS: dict[str, type] = {"int": int, "float": float, "str": str}


def _add(parser: argparse.ArgumentParser | argparse._ArgumentGroup, f: Field[Any]) -> None:
    flag = "--" + f.name.replace("_", "-")
    default = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[misc]
    kind = str(f.type).replace(" | None", "")
    help_text = f"{f.metadata['help']} (default: {default})"
    if kind == "bool":
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                            help=help_text)
    elif kind.startswith("tuple[int"):
        parser.add_argument(flag, type=int, nargs="+", default=default, metavar="N",
                            help=help_text)
    else:
        parser.add_argument(flag, type=_SCALARS[kind], default=default, help=help_text,
                            choices=f.metadata.get("choices"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Train a safe policy online (COSTAR: CRPO on (s, z) with a pretrained "
                    "encoder; MCRPO / MCUP baselines on (s, τ)), appending every rollout to "
                    "the store.")
    for f in fields(LoopConfig):
        if f.name != "rl":
            _add(parser, f)
    group = parser.add_argument_group("algorithm hyperparameters (OmniSafe defaults)")
    for f in fields(RLConfig):
        _add(group, f)
    return parser


def config_from_args(args: argparse.Namespace) -> LoopConfig:
    values = vars(args)
    rl = RLConfig(**{f.name: values[f.name] for f in fields(RLConfig)})
    return LoopConfig(**{f.name: values[f.name] for f in fields(LoopConfig) if f.name != "rl"},
                      rl=rl)


def resolve_suite(spec: str, env: str, seed: int) -> list[TaskSpec]:
    """The tasks of a suite name or comma-separated task ids, all of ``env``; a word that is
    neither is answered with the suite names (not with the task-id format)."""
    if spec not in SUITES and ":" not in spec:
        raise ValueError(f"suite {spec!r}: expected one of {', '.join(SUITES)}, or "
                         f"comma-separated task ids such as 'PointGoal:A>B@500:tau=24.5'")
    tasks = resolve_tasks(spec, env, seed)
    for task in tasks:
        if task.env != env:
            raise ValueError(f"suite {spec!r}: task {task.id} is not a {env} task")
    return tasks


def preflight(cfg: LoopConfig) -> str | None:
    """Check everything ``cfg`` names before ``train`` creates anything; returns a line when
    ``cfg.out`` already holds this run, finished (nothing to do), else None.

    Raises:
        ValueError, EncoderError, RunCheckpointError: what is wrong, in one line.
    """
    tasks = resolve_suite(cfg.suite, cfg.env, cfg.seed)
    for name in ("out", "store"):
        path = Path(getattr(cfg, name))
        if path.exists() and not path.is_dir():
            raise ValueError(f"{name} {path}: exists and is not a directory")
    if cfg.algo == "costar":
        env = gymnasium.make(env_id(cfg.env), task=tasks[0])
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        env.close()
        load_encoder(cfg.encoder, expect_obs_dim=obs_dim, expect_act_dim=act_dim)
    ckpt = Path(cfg.out) / CHECKPOINT_NAME
    if not ckpt.exists():
        return None
    state = load_checkpoint(ckpt)
    saved = {k: v for k, v in state["config"].items() if k not in _HOW_IT_RUNS}
    if isinstance(saved.get("rl"), dict):  # fields added since it was saved read as defaults
        saved["rl"] = RLConfig.from_dict(saved["rl"]).to_dict()
    wanted = {k: v for k, v in cfg.to_dict().items() if k not in _HOW_IT_RUNS}
    differ = [k for k in sorted(wanted.keys() | saved.keys()) if saved.get(k) != wanted.get(k)]
    if not differ and state["env_steps"] >= cfg.steps:
        if cfg.algo == "costar" and cfg.encoder_mode == "frozen":
            now = load_encoder(cfg.encoder).hash
            if now != state["encoder_hash"]:
                raise RunCheckpointError(
                    f"{ckpt}: finished, trained with encoder sha256 "
                    f"{str(state['encoder_hash'])[:12]}, but {cfg.encoder} is now {now[:12]}; "
                    f"choose another --out to train with it")
        return (f"{PROG}: {cfg.out} already holds this run, finished ({state['epoch']} epochs, "
                f"{state['env_steps']} env steps; {ckpt}); nothing to do (choose another --out "
                f"to train again)")
    if not cfg.resume:
        what = (f"settings differ: {', '.join(differ)}" if differ
                else f"stopped at {state['env_steps']} of {cfg.steps} env steps")
        raise RunCheckpointError(f"{ckpt}: a run is already there ({what}); pass --resume to "
                                 f"continue it or choose another --out")
    changed = _changed(saved, wanted, differ)
    if changed:  # allowed (the loop refuses the settings a resume cannot change), never silent
        print(f"{PROG}: resuming {ckpt} with settings that differ from its own: "
              f"{'; '.join(changed)}", file=sys.stderr)
    return None


def _changed(saved: dict[str, Any], wanted: dict[str, Any], differ: list[str]) -> list[str]:
    """'name: saved → wanted' per setting in ``differ``, RL hyperparameters one by one; ``steps``
    is left out, since extending a run is what a resume with more steps is for."""
    out = []
    for key in differ:
        before, after = saved.get(key), wanted.get(key)
        if key == "rl" and isinstance(before, dict) and isinstance(after, dict):
            out += [f"rl.{k}: {before.get(k)!r} → {after.get(k)!r}"
                    for k in sorted(after.keys() | before.keys()) if before.get(k) != after.get(k)]
        elif key != "steps":
            out.append(f"{key}: {before!r} → {after!r}")
    return out


def _interrupted(out: str) -> str:
    """The one line Ctrl-C prints: what the checkpoint holds and how to go on."""
    ckpt = Path(out) / CHECKPOINT_NAME
    try:
        epoch = load_checkpoint(ckpt)["epoch"]
    except (RunCheckpointError, KeyError):
        return (f"{PROG}: interrupted before a first epoch finished; nothing to resume, run the "
                f"same command again to start over")
    return (f"{PROG}: interrupted; {ckpt} holds epoch {epoch}: run the same command with "
            f"--resume to continue from it")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
        finished = preflight(cfg)
        if finished is not None:
            print(finished)
            return 0
        result = train(cfg)
    except (ValueError, StoreError, EncoderError, RunCheckpointError, RuntimeError) as error:
        # RuntimeError: Ray missing or unreachable, a rollout worker failed or was lost
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(_interrupted(args.out), file=sys.stderr)
        return 130
    last = result.last
    print(f"{result.epochs} epochs, {result.env_steps} env steps; {len(result.segments)} "
          f"segments in {cfg.store}; EpRet {last.get('charts/ep_return', float('nan')):.2f} "
          f"EpCost {last.get('charts/ep_cost', float('nan')):.1f}; checkpoint "
          f"{result.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
