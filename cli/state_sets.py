"""``knotlab tasks build|info``: the benchmark initial-state sets of a task (docs/design.md §8), as HDF5 files."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cli.main import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("tasks", help="benchmark initial-state sets")
    sub = parser.add_subparsers(dest="tasks_command", required=True, metavar="SUBCOMMAND")
    build = sub.add_parser("build", help="perturb library start states into a set of initial states")
    build.add_argument("--task", required=True, choices=["overhand", "figure_eight"])
    build.add_argument("--seed", type=int, help="seed of the set (with --n)")
    build.add_argument("--n", type=int, help="number of states")
    build.add_argument("--split", default="eval", help="group name in the file (default: eval)")
    build.add_argument("--shipped", action="store_true",
                       help="build the shipped splits instead: 100 eval (seed 1000) + 100 holdout (seed 2000)")
    build.add_argument("--library", type=Path, help="library file (default: the shipped one)")
    build.add_argument("--out", type=Path, required=True)
    build.set_defaults(func=_build)
    info = sub.add_parser("info", help="splits, sizes and seeds of a state-set file")
    info.add_argument("file", type=Path)
    info.set_defaults(func=_info)


def _build(args: argparse.Namespace) -> int:
    from core.benchmark.tasks import EVAL_SEED, HOLDOUT_SEED, SET_SIZE, TASKS, build_state_set, write_state_sets
    from core.demos.library import read_library

    if args.shipped:
        splits = [("eval", EVAL_SEED, SET_SIZE), ("holdout", HOLDOUT_SEED, SET_SIZE)]
    else:
        if args.seed is None or args.n is None:
            raise CliError("give --seed and --n (or --shipped)")
        if args.n < 1:
            raise CliError("--n must be >= 1")
        splits = [(args.split, args.seed, args.n)]
    if not args.out.parent.is_dir():
        raise CliError(f"output directory {args.out.parent} does not exist")
    try:
        library = read_library(args.library) if args.library else None
    except (FileNotFoundError, ValueError, OSError) as error:
        raise CliError(str(error)) from error
    if library is not None and library.task != args.task:
        raise CliError(f"{args.library} is a {library.task} library, not {args.task}")
    t0 = time.perf_counter()
    try:
        sets = [build_state_set(args.task, seed, n, library=library, name=name, progress=True)
                for name, seed, n in splits]
    except FileNotFoundError as error:
        raise CliError(str(error)) from error
    lib_name = args.library.name if args.library else TASKS[args.task].library_file
    write_state_sets(sets, args.out, library_file=lib_name)
    print(f"wrote {args.out}: " + ", ".join(f"{s.name} {len(s)} states (seed {s.seed})" for s in sets)
          + f" in {time.perf_counter() - t0:.0f} s")
    return 0


def _info(args: argparse.Namespace) -> int:
    from core.benchmark.tasks import read_state_sets

    try:
        sets = read_state_sets(args.file)
    except (FileNotFoundError, ValueError, OSError, KeyError) as error:
        raise CliError(str(error)) from error
    print(f"{args.file}: {args.file.stat().st_size / 1e6:.2f} MB")
    for s in sets.values():
        print(f"  {s.task} {s.name}: {len(s)} states, seed {s.seed}, from {len(set(s.sources))} library demonstrations")
    return 0
