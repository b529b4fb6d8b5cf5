"""What the learning commands (``knotlab label | train | eval | tune | report``) share: their common
options, the task and library they name, and where their files go.

Defaults put everything under ``runs/<task>/``: ``labels.h5`` (oracle labels, the app's export
layout), ``models/<feature set>_C<C>_D<D>.json`` (``QModel``), ``eval/*.json`` (per-episode
results), ``tune_*.json``; ``knotlab report`` writes ``report/README.md`` and PNG plots.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cli.main import CliError
from core.parallel.executor import EXECUTOR_KINDS

if TYPE_CHECKING:
    from core.parallel.executor import Executor, ExecutorKind


def add_task_list_options(p: argparse.ArgumentParser) -> None:
    """The options of commands that run over several tasks (report, study)."""
    p.add_argument("--task", action="append", help="task(s) (default both)")
    p.add_argument("--library", help="library HDF5 (only with one --task)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--workers", type=int)
    add_executor_options(p)


def add_executor_options(p: argparse.ArgumentParser) -> None:
    """Where simulations run (``core.parallel``): ``--executor`` and ``--ray-address``."""
    p.add_argument("--executor", choices=EXECUTOR_KINDS, default="local",
                   help="local: --workers spawned processes (default); serial: this process; ray: a Ray "
                        "cluster (--ray-address) or a local Ray (needs pip install -e '.[ray]')")
    p.add_argument("--ray-address", help="Ray cluster to join (e.g. auto, HOST:6379, ray://HOST:10001; "
                                         "default: start a local Ray); with --executor ray")


def add_options(p: argparse.ArgumentParser, *, task_required: bool = True) -> None:
    p.add_argument("--task", required=task_required, help="overhand or figure_eight")
    p.add_argument("--library", help="library HDF5 (default: the shipped one of the task)")
    p.add_argument("--runs-dir", default="runs", help="where labels, models and results go (default: runs)")
    p.add_argument("--workers", type=int, help="processes (default: all cores)")


def progress_bar(total: int, desc: str, unit: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True)


def task_spec(name: str) -> Any:
    """The ``core.benchmark.tasks`` task of that name (a ``CliError`` naming the known ones if none)."""
    from core.benchmark.tasks import get_task

    try:
        return get_task(name)
    except ValueError as error:
        raise CliError(str(error)) from None


def library_path(args: argparse.Namespace) -> str:
    """``--library``, else the shipped library of ``--task``."""
    if getattr(args, "library", None):
        path = Path(args.library)
        if not path.is_file():
            raise CliError(f"no library file at {path}")
        return str(path)
    from core.datasets import data_path

    try:
        return str(data_path(task_spec(args.task).library_file))
    except FileNotFoundError as error:
        raise CliError(f"{error} (build it with the library builder or pass --library)") from None


def run_dir(args: argparse.Namespace) -> Path:
    return Path(getattr(args, "runs_dir", None) or "runs") / args.task


def labels_path(args: argparse.Namespace) -> Path:
    return Path(args.labels) if getattr(args, "labels", None) else run_dir(args) / "labels.h5"


def labelled_executions(labels: Any) -> int:
    """Executions in a label set, with those that never reached the knot (only failure states left)."""
    return len({r.execution_id for r in labels.runs} | {f.execution_id for f in labels.all_failures
                                                          if f.execution_id is not None})


def model_file_name(feature_set: str, C: float, D: float, subset: str = "") -> str:
    return f"{feature_set}_C{C:g}_D{D:g}{subset}.json"


def workers(args: argparse.Namespace) -> int:
    return int(args.workers) if getattr(args, "workers", None) else (os.cpu_count() or 1)


def open_executor(args: argparse.Namespace) -> Executor:
    """The executor of ``--executor`` / ``--ray-address`` with ``--workers`` (ray: default the cluster's
    CPUs); close it (``with``) when done."""
    from core.parallel.executor import ExecutorUnavailable, make_executor

    kind: ExecutorKind = args.executor if getattr(args, "executor", None) else "local"
    address = getattr(args, "ray_address", None)
    n = getattr(args, "workers", None)
    if n is not None and n < 1:
        raise CliError("--workers must be >= 1")
    try:
        return make_executor(kind=kind, workers=n if kind == "ray" else workers(args), ray_address=address)
    except ExecutorUnavailable as error:
        raise CliError(str(error)) from None
    except ValueError as error:
        raise CliError(f"--executor {kind}: {error}") from None
