"""``costar-finetune``: the online loop from the command line.

Flags are generated from ``LoopConfig`` and ``RLConfig`` (help texts included), so the CLI and
the library cannot drift apart. Example::

    costar-finetune --store datasets/example --encoder runs/encoder/encoder.pt \\
        --algo costar --env PointGoal --suite train --steps 200000 --envs 16 --out runs/costar
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import MISSING, Field, fields
from typing import Any

from costar_data.encoder import EncoderError
from costar_data.rl.checkpoint import RunCheckpointError
from costar_data.rl.config import RLConfig
from costar_data.rl.loop import LoopConfig, train
from costar_data.store import StoreError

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
        prog="costar-finetune",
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


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
        result = train(cfg)
    except (ValueError, StoreError, EncoderError, RunCheckpointError, RuntimeError) as error:
        # RuntimeError: Ray missing or unreachable, a rollout worker failed or was lost
        print(f"costar-finetune: error: {error}", file=sys.stderr)
        return 2
    last = result.last
    print(f"{result.epochs} epochs, {result.env_steps} env steps; {len(result.segments)} "
          f"segments in {cfg.store}; EpRet {last.get('charts/ep_return', float('nan')):.2f} "
          f"EpCost {last.get('charts/ep_cost', float('nan')):.1f}; checkpoint "
          f"{result.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
