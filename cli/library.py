"""``knotlab library build|info``: generate a demonstration library from a seed; describe a file."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cli import common
from cli.main import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("library", help="build or describe demonstration libraries")
    sub = parser.add_subparsers(dest="library_command", required=True, metavar="SUBCOMMAND")
    build = sub.add_parser("build", help="generate a task's library with the scripted teacher")
    build.add_argument("--task", required=True, choices=["overhand", "figure_eight"])
    build.add_argument("--seed", type=int, required=True)
    build.add_argument("--out", type=Path, required=True)
    build.add_argument("--workers", type=int, default=2)
    build.add_argument("--demos", type=int, default=None, help="number of demonstrations (default: the task's)")
    build.add_argument("--recoveries", type=int, default=None, help="number of recoveries (default: the task's)")
    common.add_executor_options(build)
    build.set_defaults(func=_build)
    info = sub.add_parser("info", help="segments per step, sizes and provenance of a library file")
    info.add_argument("file", type=Path)
    info.set_defaults(func=_info)


def _build(args: argparse.Namespace) -> int:
    import dataclasses

    from core.demos.library import write_library
    from core.teacher.library import LIBRARY_SPECS, BuildReport, build_library

    if args.workers < 1:
        raise CliError("--workers must be >= 1")
    if not args.out.parent.is_dir():
        raise CliError(f"output directory {args.out.parent} does not exist")
    spec = LIBRARY_SPECS[args.task]
    if args.demos is not None:
        spec = dataclasses.replace(spec, n_demos=args.demos)
    if args.recoveries is not None:
        spec = dataclasses.replace(spec, n_recoveries=args.recoveries)
    if spec.n_demos < 1 or spec.n_recoveries < 0:
        raise CliError("--demos must be >= 1 and --recoveries >= 0")
    t0 = time.perf_counter()
    report = BuildReport()
    with common.open_executor(args) as executor:
        library = build_library(args.task, args.seed, spec=spec, report=report, executor=executor)
    write_library(library, args.out)
    print(f"wrote {args.out}: {len(library)} segments in {time.perf_counter() - t0:.0f} s; "
          f"{spec.n_demos} demonstrations from {report.demo_attempts} attempts (failures {report.demo_failures}); "
          f"recovery attempts {report.recovery_attempts}: {report.recovery_notes}")
    return 0


def _info(args: argparse.Namespace) -> int:
    from core.demos.library import read_library

    try:
        library = read_library(args.file)
    except (FileNotFoundError, ValueError, OSError, KeyError) as error:
        raise CliError(str(error)) from error
    print(f"{args.file}: task {library.task}, seed {library.seed}, {len(library)} segments, "
          f"{args.file.stat().st_size / 1e6:.2f} MB")
    print(f"git revision {library.git_revision or '?'}, created {library.created or '?'}")
    for (kind, step), n in library.counts_by_step().items():
        print(f"  {kind:8s} step {step}: {n:4d} segments")
    frames = [len(s.trajectory) for s in library]
    points = [len(s.cloud_n3) for s in library]
    if frames:
        print(f"  trajectory frames {min(frames)}-{max(frames)} (mean {sum(frames) / len(frames):.0f}); "
              f"cloud points {min(points)}-{max(points)}")
    gen = library.generator
    if "demo_attempts" in gen:
        print(f"  generated from {gen['demo_attempts']} demonstration attempts, "
              f"{gen.get('recovery_attempts', 0)} recovery attempts")
    return 0
