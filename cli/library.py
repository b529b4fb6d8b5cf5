"""``knotlab library build|info|replay-rates``: generate a demonstration library from a seed; describe a
file; measure how reliably each of its segments does its step (``core.learning.replay_rates``)."""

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
    build.add_argument("--robust-copies", type=int, default=None,
                       help="keep a demonstration only if its recipe also ties from --robust-ties of this many "
                            "copies of its start moved by 0.2 mm (default: the task's, 0 = no check)")
    build.add_argument("--robust-ties", type=int, default=None, help="default: all --robust-copies")
    build.add_argument("--gripper", choices=["shared", "per_link"], default=None,
                       help="the grip the teacher and its copies run with (core/sim/params.py, GRIPPERS_BY_NAME; "
                            "default: the task's); recorded in the library")
    build.add_argument("--extend", type=Path, default=None,
                       help="an earlier build of the same seed that kept only recipes tying from all of fewer "
                            "copies: its verdicts are reused, and only the further copies and attempts are run "
                            "(the result is the library a fresh build gives on this machine)")
    build.add_argument("--resume", action="store_true",
                       help="continue from OUT's checkpoint (OUT with .partial.h5, written after every chunk of "
                            "attempts and removed when the build finishes) if there is one")
    common.add_executor_options(build)
    build.set_defaults(func=_build)
    info = sub.add_parser("info", help="segments per step, sizes and provenance of a library file")
    info.add_argument("file", type=Path)
    info.set_defaults(func=_info)
    rates = sub.add_parser("replay-rates", help="replay every segment on perturbed copies of a start of its step "
                                                "(the bias_cost_replay and bias_cost_cross_start features' input)")
    rates.add_argument("--task", required=True, choices=["overhand", "figure_eight"])
    rates.add_argument("--library", help="library HDF5 (default: the task's shipped one)")
    rates.add_argument("--copies", type=int, default=10, help="perturbed copies per segment (default 10)")
    rates.add_argument("--seed", type=int, default=0)
    rates.add_argument("--starts", choices=["own", "others"], default="own",
                       help="own: the segment's recorded start; others: other demonstrations' starts of its step")
    rates.add_argument("--out", type=Path, required=True,
                       help="JSON (the shipped files the features read: core/data/<task>_replay_rates.json, "
                            "<task>_cross_start_rates.json)")
    rates.add_argument("--workers", type=int, default=2)
    common.add_executor_options(rates)
    rates.set_defaults(func=_replay_rates)


def _build(args: argparse.Namespace) -> int:
    import dataclasses

    from core.demos.library import DemoLibrary, write_library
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
    if args.robust_copies is not None or args.robust_ties is not None:
        copies = spec.robust_copies if args.robust_copies is None else args.robust_copies
        ties = copies if args.robust_ties is None else args.robust_ties
        if copies < 0:
            raise CliError(f"--robust-copies must be >= 0, got {copies}")
        if not 0 <= ties <= copies:
            raise CliError(f"--robust-ties must be within 0..--robust-copies ({copies}), got {ties}")
        spec = dataclasses.replace(spec, robust_copies=copies, robust_ties=ties)
    if args.gripper is not None:
        from core.sim.params import GRIPPERS_BY_NAME

        spec = dataclasses.replace(spec, gripper=GRIPPERS_BY_NAME[args.gripper])
    partial = checkpoint_path(args.out)
    earlier_path = partial if args.resume and partial.exists() else args.extend
    earlier = None
    if earlier_path is not None:
        from core.demos.library import read_library
        from core.teacher.library import earlier_build

        option = "--resume" if earlier_path == partial else "--extend"
        try:
            earlier = read_library(earlier_path)
            earlier_build(earlier, args.seed, spec)
        except (FileNotFoundError, OSError, KeyError, ValueError) as error:
            raise CliError(f"{option} {earlier_path}: {error}") from error
        print(f"{option}: {sum(s.kind == 'demo' and s.step == 0 for s in earlier)} demonstrations from {earlier_path}")

    def save_checkpoint(library: DemoLibrary) -> None:
        tmp = partial.with_suffix(".tmp")
        write_library(library, tmp)
        tmp.replace(partial)  # a build killed while writing keeps the previous checkpoint

    t0 = time.perf_counter()
    report = BuildReport()
    with common.open_executor(args) as executor:
        library = build_library(args.task, args.seed, spec=spec, report=report, executor=executor, extend=earlier,
                                checkpoint=save_checkpoint)
    write_library(library, args.out)
    partial.unlink(missing_ok=True)
    print(f"wrote {args.out}: {len(library)} segments in {time.perf_counter() - t0:.0f} s; "
          f"{spec.n_demos} demonstrations from {report.demo_attempts} attempts (failures {report.demo_failures}); "
          f"recovery attempts {report.recovery_attempts}: {report.recovery_notes}")
    return 0


def checkpoint_path(out: Path) -> Path:
    """Where ``knotlab library build --out OUT`` keeps its checkpoint: OUT.partial.h5."""
    return out.with_name(f"{out.stem}.partial.h5")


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


def _replay_rates(args: argparse.Namespace) -> int:
    from core.learning.replay_rates import measure_replay_rates, write_replay_rates

    if args.copies < 1:
        raise CliError("--copies must be >= 1")
    if not args.out.parent.is_dir():
        raise CliError(f"output directory {args.out.parent} does not exist")
    library_path = common.library_path(args)
    t0 = time.perf_counter()
    with common.open_executor(args) as executor:
        bar = common.progress_bar(0, f"replays {args.task}", "replay")

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        rates = measure_replay_rates(args.task, library_path, copies=args.copies, seed=args.seed,
                                     starts=args.starts, executor=executor, progress=progress)
        bar.close()
    write_replay_rates(rates, args.out)
    done = sum(c[0] for c in rates.counts.values())
    replays = sum(c[1] for c in rates.counts.values())
    print(f"wrote {args.out}: {len(rates.counts)} segments x {args.copies} copies of {args.starts} starts; "
          f"{done} of {replays} replays did their step ({time.perf_counter() - t0:.0f} s)")
    return 0
