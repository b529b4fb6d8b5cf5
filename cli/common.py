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
from typing import Any

from cli.main import CliError


def add_task_list_options(p: argparse.ArgumentParser) -> None:
    """The options of commands that run over several tasks (report, study)."""
    p.add_argument("--task", action="append", help="task(s) (default both)")
    p.add_argument("--library", help="library HDF5 (only with one --task)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--workers", type=int)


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


def model_file_name(feature_set: str, C: float, D: float, subset: str = "") -> str:
    return f"{feature_set}_C{C:g}_D{D:g}{subset}.json"


def workers(args: argparse.Namespace) -> int:
    return int(args.workers) if getattr(args, "workers", None) else (os.cpu_count() or 1)
