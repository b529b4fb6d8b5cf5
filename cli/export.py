"""``knotlab export``: the labels out of the database (``labels``) and a demonstration library (``library``)."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from cli.main import CliError
from cli.serve import database_url


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("export", help="export labels or a demonstration library to HDF5")
    what = parser.add_subparsers(dest="what", required=True, metavar="WHAT")
    labels = what.add_parser(
        "labels",
        help="labelled executions and failure states, in the original layout plus richer fields",
        description="Write every committed step as a group {execution}-{step:02d} (cloud_xyz, action, knot, "
        "pred, rope_state, candidates/) and the failure states as f{k}.",
    )
    labels.add_argument("--db", required=True, metavar="URL", help="SQLAlchemy URL or SQLite file path")
    labels.add_argument("--out", required=True, type=Path, metavar="FILE", help="HDF5 file to write")
    labels.add_argument("--task", default=None, help="only this task (default: all)")
    labels.add_argument("--complete-only", action="store_true", help="only executions that ended in the knot")
    labels.add_argument("--reviewed", choices=("all", "accepted", "not_rejected"), default="all",
                        help="all steps (default); accepted: only steps a second labeller accepted; not_rejected: "
                        "all but the rejected ones (an execution is cut at its first excluded step)")
    labels.set_defaults(func=run_labels)
    library = what.add_parser("library", help="a demonstration library (the shipped one of a task, or FILE)")
    source = library.add_mutually_exclusive_group(required=True)
    source.add_argument("--task", help="the task whose shipped library to export")
    source.add_argument("--library", type=Path, metavar="FILE", help="a library file to check and copy")
    library.add_argument("--out", required=True, type=Path, metavar="FILE", help="HDF5 file to write")
    library.set_defaults(func=run_library)


def run_library(args: argparse.Namespace) -> int:
    from core.datasets import data_path
    from core.demos.library import read_library

    try:
        source = data_path(f"{args.task}_library.h5") if args.task else args.library
        library = read_library(source)  # refuse to export a file that is not a readable library
    except (FileNotFoundError, OSError, ValueError, KeyError) as error:
        raise CliError(str(error)) from None
    if not args.out.parent.exists():
        raise CliError(f"directory {args.out.parent} does not exist")
    shutil.copyfile(source, args.out)
    print(f"wrote {args.out}: {len(library)} segments of task {library.task}")
    return 0


def run_labels(args: argparse.Namespace) -> int:
    from db.export import export_labels
    from db.migrate import current_revision, head_revision
    from db.session import create_db_engine, create_session_factory

    url = database_url(args.db)
    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).exists():
        raise CliError(f"no database at {url}")
    if not args.out.parent.exists():
        raise CliError(f"directory {args.out.parent} does not exist")
    revision = current_revision(url)
    if revision != head_revision():
        # Exporting is read-only: never migrate someone's database as a side effect.
        raise CliError(
            f"database {url} is at schema revision {revision}, expected {head_revision()}: "
            "start `knotlab serve` on it once to upgrade it"
        )
    engine = create_db_engine(url)
    try:
        with create_session_factory(engine)() as session:
            summary = export_labels(session, args.out, task=args.task, include_incomplete=not args.complete_only,
                                    reviewed=args.reviewed)
    finally:
        engine.dispose()
    print(
        f"wrote {summary.path}: {summary.n_steps} labelled steps from {summary.n_executions} executions, "
        f"{summary.n_failures} failure states"
    )
    return 0
