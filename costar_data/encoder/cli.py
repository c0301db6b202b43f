"""``costar-pretrain-encoder``: pretrain the Safe Task Encoder on a store.

    costar-pretrain-encoder                                  # datasets/example → runs/encoder
    costar-pretrain-encoder --store datasets/point-goal-multi --steps 1500 --arch mlp
    torchrun --nproc_per_node 2 -m costar_data.encoder.cli --store datasets/point-goal  # DDP

Flags are generated from ``PretrainConfig`` and ``EncoderConfig``, so their help is the
configs' field documentation. When ``--out`` already holds an encoder trained with the same
settings, it is reused (one line says so) rather than trained again, so a re-run pipeline keeps
the encoder its finetuned runs were trained with. Exit status: 0 done or reused, 1 bad data or
settings, 2 a bad command line, 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from pathlib import Path
from typing import Any

import torch

from costar_data.encoder.checkpoint import load
from costar_data.encoder.config import EncoderConfig, PretrainConfig
from costar_data.encoder.data import open_store, store_fingerprint
from costar_data.encoder.errors import EncoderError
from costar_data.encoder.train import CHECKPOINT_NAME, pretrain

PROG = "costar-pretrain-encoder"


def _scalar_type(hint: Any) -> type:
    args = [arg for arg in typing.get_args(hint) if arg is not type(None)]
    return args[0] if args else hint


def _add_fields(parser: argparse.ArgumentParser, cls: type, title: str) -> None:
    group = parser.add_argument_group(title)
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        flag = "--" + field.name.replace("_", "-")
        help_text = field.metadata["help"]
        kind = _scalar_type(hints[field.name])
        if kind is bool and field.default:
            group.add_argument(f"--no-{field.name.replace('_', '-')}", dest=field.name,
                               action="store_false", default=field.default,
                               help=f"turn off: {help_text}")
            continue
        if kind is bool:
            group.add_argument(flag, action="store_true", help=help_text)
            continue
        default = "" if field.default is None else f" (default: {field.default})"
        group.add_argument(flag, type=kind, default=field.default,
                           choices=field.metadata.get("choices"), help=help_text + default)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Pretrain the COSTAR Safe Task Encoder with "
                     "InfoNCE on a trajectory store; writes a checkpoint, metrics.csv and plots. "
                     "Under `torchrun --nproc_per_node N` it trains with DistributedDataParallel "
                     "and --groups is per rank (docs/SCALING.md).")
    _add_fields(parser, PretrainConfig, "run")
    _add_fields(parser, EncoderConfig, "model")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch intra-op threads (default: torch's own, one per core). "
                             "Pass 1 on a machine busy with other runs, where more threads "
                             "contend for the same cores")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _configs(args: argparse.Namespace) -> tuple[PretrainConfig, EncoderConfig]:
    def pick(cls: type) -> dict[str, Any]:
        return {field.name: getattr(args, field.name) for field in dataclasses.fields(cls)}

    return PretrainConfig(**pick(PretrainConfig)), EncoderConfig(**pick(EncoderConfig))


def _already_trained(run: PretrainConfig, model: EncoderConfig) -> str | None:
    """A line saying ``run.out`` holds an encoder trained with exactly these settings, or None
    (no checkpoint there, an unreadable one, or other settings: train, replacing it)."""
    path = Path(run.out) / CHECKPOINT_NAME
    if not path.is_file():
        return None
    try:
        encoder = load(path)
    except EncoderError:
        return None
    saved = encoder.metadata["metrics"].get("pretrain_config")
    if isinstance(saved, dict):  # a flag added since the checkpoint was made had its default
        saved = {field.name: field.default for field in dataclasses.fields(PretrainConfig)} | saved
    if saved != dataclasses.asdict(run) or encoder.config != model:
        return None
    then = encoder.metadata["store"].get("segments")
    now = store_fingerprint(run.store, skip=_damaged(run))["segments"]
    changed = ("" if then == now
               else f"; the store has changed since ({then} segments then, {now} now)")
    return (f"{PROG}: {path} was trained with these settings; reusing it (sha256 "
            f"{encoder.hash[:12]}){changed}; delete it or choose another --out to train again")


def _damaged(run: PretrainConfig) -> set[str]:
    """The segments a ``--skip-damaged`` run leaves out (none without the flag)."""
    if not run.skip_damaged:
        return set()
    return set(open_store(run.store, skip_damaged=True).catalog().damaged)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.threads is not None:
            if args.threads < 1:
                raise ValueError(f"--threads {args.threads}: expected an integer >= 1")
            torch.set_num_threads(args.threads)
        run_config, model_config = _configs(args)
        reused = _already_trained(run_config, model_config)
        if reused is not None:
            print(reused)
            return 0
        result = pretrain(run_config, model_config, progress=not args.quiet)
    except (EncoderError, ValueError, OSError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; nothing written", file=sys.stderr)
        return 130
    if result is not None:  # None on torchrun ranks other than 0, which write nothing
        print(result.summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
