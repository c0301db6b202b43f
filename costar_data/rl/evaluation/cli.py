"""``costar-eval``: evaluate trained runs side by side on a task suite.

    costar-eval --run runs/costar runs/mcrpo --suite ood-threshold --episodes 20 --out runs/eval

By default the runs are evaluated on their own training tasks (the suite and seed each run's
checkpoint records); ``--suite`` and ``--suite-seed`` choose other tasks. Writes ``eval.json``,
``eval.csv``, ``table.md`` (Table-1 style: return / cost, mean ± std) and
``training_curves.png`` (plus ``threshold_plot.png`` when the tasks differ in τ) into ``--out``,
and prints the table and the plot paths. With ``--mixture F`` each run is evaluated as the
uniform mixture of its policy snapshots from the last F of its training (``costar-finetune
--snapshot-every``) instead of its last policy. Exit status: 0 done, 1 bad runs, suite or data,
2 a bad command line, 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import torch

from costar_data.encoder import EncoderError
from costar_data.rl.cli import resolve_suite
from costar_data.rl.evaluation.evaluate import TaskResult, evaluate_mixture, evaluate_task
from costar_data.rl.evaluation.report import write_report
from costar_data.rl.policy import TrainedPolicy, load_policy, load_snapshots
from costar_data.rl.run.checkpoint import RunCheckpointError
from costar_data.store import Store, StoreError
from costar_data.tasks import SUITES, TaskSpec

PROG = "costar-eval"


DESCRIPTION = ("Evaluate trained costar-finetune runs side by side on a task suite (by default "
               "their own training tasks) and write a results table, JSON, CSV and plots.")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=DESCRIPTION)
    p.add_argument("--run", nargs="+", required=True, type=Path,
                   help="run directories of costar-finetune (several for a comparison)")
    p.add_argument("--suite", default=None,
                   help=f"{', '.join(SUITES)}, or comma-separated task ids (default: the tasks "
                        f"the runs trained on)")
    p.add_argument("--suite-seed", type=int, default=None,
                   help="seed that draws the suite's tasks, e.g. the train suite's τ (default: "
                        "the runs' training seed)")
    p.add_argument("--episodes", type=int, default=20,
                   help="episodes per task and run (default: 20)")
    p.add_argument("--envs", type=int, default=10, help="parallel envs per task (default: 10)")
    p.add_argument("--seed", type=int, default=12345,
                   help="seeds the evaluation envs (default: 12345)")
    p.add_argument("--stochastic", action="store_true",
                   help="sample actions instead of taking the policy's mean")
    p.add_argument("--mixture", type=float, default=None, metavar="F",
                   help="evaluate each run as the uniform mixture of its policy snapshots "
                        "(costar-finetune --snapshot-every) from the last F of its training, "
                        "e.g. 0.5, the episodes split evenly among them, instead of its last "
                        "policy: a Lagrangian multiplier oscillates, and the mixture averages "
                        "over its cycle (default: the last policy)")
    p.add_argument("--store", type=Path, default=None,
                   help="also write every evaluation episode to this store (default: none)")
    p.add_argument("--out", type=Path, default=Path("runs/eval"),
                   help="output directory (default: runs/eval)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch intra-op threads (default: 1)")
    p.add_argument("--max-episode-steps", type=int, default=None, help=argparse.SUPPRESS)
    return p


def eval_tasks(policies: list[TrainedPolicy], suite: str | None, suite_seed: int | None
               ) -> tuple[list[TaskSpec], str, int]:
    """The tasks to evaluate on, the suite they come from and the seed that drew them: the runs'
    own training tasks unless ``suite`` (and ``suite_seed``) say otherwise."""
    envs = sorted({p.config.env for p in policies})
    if len(envs) > 1:
        raise ValueError(f"--run: runs of different envs ({', '.join(envs)})")
    trained = sorted({(p.config.suite, p.config.seed) for p in policies})
    if suite is None and len(trained) > 1:
        raise ValueError(f"--run: the runs trained on different tasks ("
                         f"{'; '.join(f'suite {s} seed {n}' for s, n in trained)}); pass --suite")
    seeds = sorted({n for _, n in trained})
    if suite_seed is None and len(seeds) > 1:
        raise ValueError(f"--run: the runs trained with seeds {seeds}; pass --suite-seed")
    suite = trained[0][0] if suite is None else suite
    seed = seeds[0] if suite_seed is None else suite_seed
    return resolve_suite(suite, envs[0], seed), suite, seed


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes {args.episodes}: expected at least 1")
        if args.mixture is not None and not 0.0 < args.mixture <= 1.0:
            raise ValueError(f"--mixture {args.mixture}: expected a fraction in (0, 1]")
        torch.set_num_threads(max(1, args.threads))
        policies = [load_policy(run) for run in args.run]
        mixtures = [load_snapshots(run, args.mixture) for run in args.run] if args.mixture else []
        for components in mixtures:
            print(f"{components[0].run_dir}: the mixture of its policy snapshots of epochs "
                  f"{', '.join(str(p.epochs) for p in components)}")
        tasks, suite, suite_seed = eval_tasks(policies, args.suite, args.suite_seed)
        own = ", the runs' own training tasks" if args.suite is None else ""
        print(f"evaluating on {len(tasks)} tasks of suite {suite} (seed {suite_seed}{own})")
        store = Store(args.store, create=True) if args.store else None
        results: list[TaskResult] = []
        runs: dict[str, list[Path]] = defaultdict(list)
        for i, policy in enumerate(policies):
            runs[policy.method].append(policy.run_dir)
            play = (partial(evaluate_mixture, mixtures[i]) if mixtures
                    else partial(evaluate_task, policy))
            for task in tasks:
                results.append(play(task, args.episodes, args.envs, args.seed, args.stochastic,
                                    store, args.max_episode_steps))
    except (ValueError, StoreError, EncoderError, RunCheckpointError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; nothing written to {args.out} (an evaluation is not "
              f"resumable: run it again)", file=sys.stderr)
        return 130
    meta = {"suite": suite, "suite_seed": suite_seed, "episodes": args.episodes,
            "seed": args.seed, "stochastic": args.stochastic, "mixture": args.mixture,
            "snapshots": {str(c[0].run_dir): [p.epochs for p in c] for c in mixtures},
            "runs": [str(r) for r in args.run]}
    paths = write_report(args.out, results, runs, meta)
    print(paths["table"].read_text(), end="")
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
