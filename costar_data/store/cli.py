"""``costar-data``: inspect, verify, recover and export trajectory stores.

A thin shell over the library: every subcommand is one call into ``costar_data.store``. Problems
print one line, ``costar-data: error: <file>: <problem>``, and exit with status 1 (2 for a bad
command line, as argparse does; 130 on Ctrl-C); no tracebacks. ``info`` still reports the healthy
segments of a store with damaged ones, names each damaged file, and lists unfinished ``.partial``
segments with a pointer at ``recover``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from costar_data.store.catalog import partial_names
from costar_data.store.errors import StoreError
from costar_data.store.export import export_parquet
from costar_data.store.export_minari import export_minari
from costar_data.store.reader import Store
from costar_data.store.recovery import RecoveryResult, partial_in_use, recover_store
from costar_data.store.verify import verify_file, verify_store

PROG = "costar-data"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Inspect, verify, recover and export COSTAR trajectory stores "
                               "(directories of MCAP segments).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    info = sub.add_parser("info", help="per-task table of episodes, steps, return, cost, τ",
                          description="Print one row per task: episodes, steps, mean return, "
                                      "mean cost, τ, violation rate (cost > τ) and bytes on disk, "
                                      "then a totals line, unfinished .partial segments and "
                                      "damaged segments (left out of the table; exit 1).")
    info.add_argument("store", type=Path, help="store directory (holds segments/)")

    verify = sub.add_parser("verify", help="read and check every record of a store or segment",
                            description="Read every record; check CRCs, schemas, dims and counts "
                                        "against the summary and episode summaries. Exit 1 on "
                                        "any problem, naming the file.")
    verify.add_argument("target", type=Path, help="a store directory or one .mcap segment")

    recover = sub.add_parser("recover", help="salvage .partial segments left by crashed writers",
                             description="Rewrite the whole episodes of every .partial segment "
                                         "that no live writer holds into a closed segment; the "
                                         "original moves to segments/.recovered/.")
    recover.add_argument("store", type=Path, help="store directory")

    export = sub.add_parser("export", help="write transitions to Parquet or a Minari dataset",
                            description="Export transitions (task, episode, t, obs, action, "
                                        "reward, next_obs, cost, threshold, terminated, "
                                        "truncated) to one Parquet file, or as a Minari dataset "
                                        "(per-step cost, threshold and task_id in its infos; "
                                        "needs pip install \"costar_data[minari]\").")
    export.add_argument("store", type=Path, help="store directory")
    export.add_argument("out", type=Path,
                        help="parquet: output file; minari: dataset id such as "
                             "costar/PointGoal/example-v0, written under $MINARI_DATASETS_PATH "
                             "(default ~/.minari/datasets). Written aside, then renamed")
    export.add_argument("--format", choices=["parquet", "minari"], default="parquet",
                        help="output format (default: parquet)")
    export.add_argument("--task", action="append", default=None, metavar="TASK_ID",
                        help="export only this task id (repeat for several; default all)")
    return parser


def _info(path: Path) -> int:
    store = Store(path, skip_damaged=True)
    rows = store.episodes()
    columns = {c: rows.column(c).to_numpy() for c in ("steps", "return", "cost", "threshold",
                                                      "violated", "chunk_length")}
    tasks = rows.column("task").to_numpy(zero_copy_only=False)
    header = ("task", "episodes", "steps", "mean return", "mean cost", "τ", "violations",
              "bytes")
    lines = []
    for task in [t.id for t in store.tasks()]:
        m = tasks == task
        lines.append(_row(task, m.sum(), columns, m))
    everything = np.ones(len(tasks), bool)
    total = _row(f"total ({len(store.catalog().segments)} segments)", len(tasks), columns,
                 everything)
    widths = [max(len(r[i]) for r in [header, *lines, total]) for i in range(len(header))]
    for line in [header, *lines, total]:
        print("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                        for i, (c, w) in enumerate(zip(line, widths, strict=True))))
    _unfinished(store)
    damaged = store.catalog().damaged
    for name, problem in damaged.items():
        print(f"{PROG}: error: {store.segments_dir / name}: {problem} (left out of the table "
              f"above; `{PROG} recover {store.path}` salvages its whole episodes)",
              file=sys.stderr)
    return 1 if damaged else 0


def _unfinished(store: Store) -> None:
    """The .partial segments the table does not count, and what to do about them."""
    partials = partial_names(store.segments_dir)
    if not partials:
        return
    stopped = [name for name in partials if _stopped(store.segments_dir / name)]
    print(f"unfinished: {len(partials)} .partial segments ({sum(partials.values())} bytes), "
          f"not counted above:")
    for name, size in partials.items():
        state = "left by a writer that stopped" if name in stopped else "being written"
        print(f"  {name}  {size} bytes  {state}")
    if stopped:
        print(f"`{PROG} recover {store.path}` salvages the whole episodes of the "
              f"{len(stopped)} left by stopped writers")


def _row(name: str, n: int, columns: dict[str, np.ndarray], m: np.ndarray) -> tuple[str, ...]:
    if n == 0:
        return (name, "0", "0", "-", "-", "-", "-", "0")
    taus = np.unique(columns["threshold"][m])
    tau = f"{taus[0]:g}" if len(taus) == 1 else f"{taus.min():g}..{taus.max():g}"
    return (name, str(n), str(int(columns["steps"][m].sum())),
            f"{columns['return'][m].mean():.3f}", f"{columns['cost'][m].mean():.3f}", tau,
            f"{columns['violated'][m].mean():.1%}", str(int(columns["chunk_length"][m].sum())))


def _stopped(partial: Path) -> bool:
    """True for a .partial no live writer holds (one closed meanwhile counts as live)."""
    try:
        return not partial_in_use(partial)
    except FileNotFoundError:
        return False


def _verify(target: Path) -> int:
    if target.is_dir():
        Store(target)  # a clear error when it is not a store
        reports = verify_store(target)
    elif target.exists():
        reports = [verify_file(target)]
    else:
        raise FileNotFoundError(2, "No such file or directory", str(target))
    bad = 0
    for r in reports:
        if r.problem is not None:
            bad += 1
            print(f"{PROG}: error: {r.path}: {r.problem}", file=sys.stderr)
        elif r.note is not None:
            print(f"skip {r.path}: {r.note}")
        else:
            print(f"ok   {r.path}: {r.episodes} episodes, {r.messages} messages")
    print(f"{len(reports) - bad} ok, {bad} with problems")
    return 1 if bad else 0


def _recover(store: Store) -> int:
    results = recover_store(store.segments_dir)
    for r in results:
        if r.in_use:
            print(f"skip {r.partial}: in use by a live writer")
            continue
        into = f" into {r.segment.name}" if r.segment else ""
        print(f"recovered {r.partial.name}: kept {r.kept} episodes{into}; {_lost(r)}; "
              f"original moved to {r.moved_to}")
    kept = sum(r.kept for r in results)
    cut = [r for r in results if r.unread_bytes]
    lost = sum(r.lost for r in results if not r.unread_bytes)
    tail = (f"; {len(cut)} cut short, each losing everything after its last readable byte "
            f"(at least one episode each)" if cut else "")
    print(f"{len(results)} segments to recover: kept {kept} episodes, lost {lost} seen "
          f"incomplete{tail}")
    return 0


def _lost(r: RecoveryResult) -> str:
    """What was lost, saying only what the file shows: a cut-off file hides how much."""
    if not r.unread_bytes:
        return f"lost {r.lost} episodes seen incomplete ({r.stopped})"
    return (f"lost at least {r.lost} episode{'s' if r.lost != 1 else ''}: the last "
            f"{r.unread_bytes} bytes cannot be read ({r.stopped}), and how many episodes they "
            f"held is not recorded anywhere")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "info":
            return _info(args.store)
        elif args.command == "verify":
            return _verify(args.target)
        elif args.command == "recover":
            return _recover(Store(args.store))
        elif args.command == "export" and args.format == "minari":
            where, episodes, steps = export_minari(Store(args.store), str(args.out), args.task)
            print(f"wrote {episodes} episodes ({steps} transitions) to Minari dataset "
                  f"{args.out} at {where}")
        elif args.command == "export":
            n = export_parquet(Store(args.store), args.out, args.task)
            print(f"wrote {n} transitions to {args.out}")
    except StoreError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"{PROG}: error: {exc.filename or args.command}: {exc.strerror or exc}",
              file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; {_INTERRUPTED[args.command]}", file=sys.stderr)
        return 130
    return 0


_INTERRUPTED = {
    "info": "nothing changed",
    "verify": "nothing changed",
    "recover": "originals stay in segments/.recovered/; run the same command again to finish",
    "export": "nothing written (the output is written aside and renamed only when complete)",
}


if __name__ == "__main__":
    sys.exit(main())
