"""``costar-collect``: build or extend a dataset from a recipe file or flags.

    costar-collect                              # small default dataset under datasets/default
    costar-collect datasets/point-goal.toml     # a shipped recipe
    costar-collect --env SwimmerVelocity --suite multi --episodes 5 --workers 2
    costar-collect datasets/point-goal.toml --backend ray --address auto --workers 32

Re-running a recipe collects only the episodes its store does not hold yet (nothing, when all are
there; ``costar_data.collect.rerun``); ``--add`` collects the recipe's episode count again, as new
episodes. Exit status: 0 done, 1 bad input or a failed run, 2 a bad command line, 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields

from costar_data.collect.collector import collect_all
from costar_data.collect.recipe import Recipe
from costar_data.collect.rerun import plan
from costar_data.store import StoreError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="costar-collect",
        description="Collect episodes of dynamic-safety tasks into an MCAP trajectory store. "
        "Flags override the recipe file's keys; with neither, a small default dataset "
        f"({Recipe().episodes} episodes of each of the {Recipe().n_tasks} PointGoal train tasks) "
        "is written to datasets/default. Re-running a recipe collects only the episodes the "
        "store does not hold yet (nothing when all are there); --add collects more.",
    )
    parser.add_argument("recipe", nargs="?", help="recipe TOML file (see datasets/*.toml)")
    for f in fields(Recipe):
        flag = "--" + f.name.replace("_", "-")
        kind = int if f.type in ("int", int) else str
        default_text = (" (default: none, the suite's tasks)" if f.name == "tasks"
                        else f" (default: {f.default!r})")
        parser.add_argument(flag, type=kind, default=None, help=f.metadata["help"] + default_text)
    parser.add_argument("--add", action="store_true",
                        help="collect the recipe's episodes per task again, as new episodes "
                             "(the next episode seeds), even when the store holds them all")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def recipe_from_args(args: argparse.Namespace) -> Recipe:
    overrides = {f.name: getattr(args, f.name) for f in fields(Recipe)}
    if overrides["tasks"] is not None:
        overrides["tasks"] = tuple(t.strip() for t in overrides["tasks"].split(",") if t.strip())
    if args.recipe:
        return Recipe.from_toml(args.recipe, **overrides)
    return Recipe(**{k: v for k, v in overrides.items() if v is not None})


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        recipe = recipe_from_args(args)
        planned = plan(recipe, add=args.add)
        if planned.held:
            print(f"costar-collect: {planned.describe(recipe, args.add)}")
        if not planned.jobs:
            return 0
        result = collect_all(recipe, progress=not args.quiet, jobs=planned.jobs)
    except (ValueError, StoreError, OSError, RuntimeError) as error:
        print(f"costar-collect: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("costar-collect: interrupted; finished episodes are stored, and the same command "
              "collects the rest", file=sys.stderr)
        return 130
    print(result.summary())
    if result.lost:
        print(f"costar-collect: error: {result.shortfall()}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
