"""The demonstration libraries: which file is a task's library, its ``libraries`` row, and ranking.

Each library file in use gets a ``libraries`` row (name ``{file stem}@{sha256[:12]}``: the same file
content is the same row across restarts and processes, a changed file is a new one; ``library_row``).

- The app (``LibraryRegistry``) loads one library per task at start, from its settings, with a
  cheap-registration ``BatchRegistrar`` over its clouds built once per process; ``rank(cloud)``
  orders the whole library by registration cost in one call.
- A job process (``resolve_library``) takes, in this order: ``KNOTLAB_LIBRARY_PATHS`` if that names
  the task, the newest ``libraries`` row of the task whose file exists (the app registers the
  libraries of its settings at start), the shipped ``core/data/{task}_library.h5``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from core.datasets import data_path
from core.demos.library import DemoLibrary, read_library
from core.provenance import sha256_file
from core.registration.registrar import CHEAP, COMPONENT_NAMES, BatchRegistrar
from db.models import Library
from server.labeling.task_info import known_tasks

log = logging.getLogger(__name__)


class LibraryUnavailable(LookupError):
    """A task has no usable library file (the message says why)."""


def sha256_of(path: Path) -> str:
    return sha256_file(path)


@dataclass(frozen=True)
class Ranked:
    segment_names: list[str]  # in cost order
    costs: np.ndarray  # (K,) in the same order
    components: np.ndarray  # (K, 4), COMPONENT_NAMES


@dataclass
class LoadedLibrary:
    task: str
    path: Path
    sha256: str
    library: DemoLibrary
    row_id: int
    name: str
    _registrar: BatchRegistrar | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def rank(self, cloud_n3: np.ndarray) -> Ranked:
        """Every segment ordered by cheap registration cost against ``cloud_n3`` (ties by name)."""
        with self._lock:  # one batch at a time: it already uses every core
            if self._registrar is None:
                self._registrar = BatchRegistrar(self.library.clouds, params=CHEAP)
            costs, components = self._registrar.costs(np.asarray(cloud_n3, np.float64), return_components=True)
        names = self.library.names
        order = sorted(range(len(names)), key=lambda k: (float(costs[k]), names[k]))
        return Ranked([names[k] for k in order], costs[order], components[order])


def default_library_paths() -> tuple[tuple[str, str], ...]:
    return tuple((task, str(data_path(f"{task}_library.h5"))) for task in known_tasks())


def component_dict(components_4: np.ndarray) -> dict[str, float]:
    return {name: float(value) for name, value in zip(COMPONENT_NAMES, components_4, strict=True)}


def read_task_library(path: Path, task: str) -> DemoLibrary:
    """The library at ``path``, checked to be one of ``task``; ``LibraryUnavailable`` saying why not."""
    if not path.is_file():
        raise LibraryUnavailable(f"no demonstration library for task {task!r}: {path} does not exist (build it, or "
                                 "point KNOTLAB_LIBRARY_PATHS at one)")
    try:
        library = read_library(path)
    except (OSError, ValueError, KeyError) as error:
        raise LibraryUnavailable(f"the {task!r} library {path} cannot be read: {error}") from None
    if library.task != task:
        raise LibraryUnavailable(f"{path} is a library for task {library.task!r}, not {task!r}")
    return library


def library_row(session: Session, path: Path, task: str, library: DemoLibrary, *, digest: str | None = None
                ) -> Library:
    """The ``libraries`` row of the file ``path`` (``digest``: its sha256), added (and committed) if new."""
    digest = digest or sha256_of(path)
    name = f"{path.stem}@{digest[:12]}"
    row = session.scalar(select(Library).where(Library.name == name))
    if row is None:
        session.add(Library(name=name, task=task, path=str(path), sha256=digest, n_segments=len(library),
                            segment_names=list(library.names)))
        try:
            session.commit()
        except IntegrityError:  # another process registered it at the same time
            session.rollback()
        row = session.scalars(select(Library).where(Library.name == name)).one()
    return row


def open_library(session: Session, task: str, path: Path) -> LoadedLibrary:
    """The library file ``path`` of ``task`` with its ``libraries`` row; ``LibraryUnavailable`` if unusable."""
    path = path.expanduser().resolve()
    library = read_task_library(path, task)
    digest = sha256_of(path)
    row = library_row(session, path, task, library, digest=digest)
    return LoadedLibrary(task, path, digest, library, row.id, row.name)


def _configured_path(task: str) -> Path | None:
    from server.settings import settings_from_env

    try:
        paths = settings_from_env().library_paths
    except ValueError as error:
        log.warning("ignoring the KNOTLAB_* settings of this process: %s", error)
        return None
    return next((Path(p).expanduser() for t, p in paths or () if t == task), None)


def resolve_library(session: Session, task: str) -> LoadedLibrary:
    """The task's library in a process without a registry (a job's; the order is in the module docstring)."""
    configured = _configured_path(task)
    if configured is not None:
        return open_library(session, task, configured)
    for row in session.scalars(select(Library).where(Library.task == task).order_by(Library.id.desc())):
        if Path(row.path).is_file():
            return open_library(session, task, Path(row.path))
    from core.benchmark.tasks import get_task
    from core.datasets import data_path

    try:
        shipped = data_path(get_task(task).library_file)
    except FileNotFoundError as error:
        raise LibraryUnavailable(f"no demonstration library for task {task!r}: {error}") from None
    return open_library(session, task, shipped)


def library_by_id(session: Session, task: str, row_id: int | None) -> LoadedLibrary:
    """The library of ``libraries`` row ``row_id`` if its file is still there, else ``resolve_library``."""
    row = session.get(Library, row_id) if row_id is not None else None
    if row is not None and Path(row.path).is_file():
        return open_library(session, task, Path(row.path))
    return resolve_library(session, task)


class LibraryRegistry:
    """task -> loaded library, and task -> why it is missing."""

    def __init__(self) -> None:
        self.loaded: dict[str, LoadedLibrary] = {}
        self.missing: dict[str, str] = {}

    @classmethod
    def load(cls, paths: Sequence[tuple[str, str]], session_factory: sessionmaker[Session]) -> LibraryRegistry:
        registry = cls()
        for task, raw_path in paths:
            try:
                with session_factory() as session:
                    lib = open_library(session, task, Path(raw_path))
            except LibraryUnavailable as error:
                registry.missing[task] = str(error)
                continue
            registry.loaded[task] = lib
            log.info("library %s: %d segments for task %s", lib.name, len(lib.library), task)
        for reason in registry.missing.values():
            log.warning("%s", reason)
        return registry

    def get(self, task: str) -> LoadedLibrary:
        """The task's library; LookupError with the reason if it is not loaded."""
        try:
            return self.loaded[task]
        except KeyError:
            reason = self.missing.get(task, f"no demonstration library is configured for task {task!r}")
            raise LookupError(reason) from None

    def by_row_id(self, row_id: int | None) -> LoadedLibrary | None:
        return next((lib for lib in self.loaded.values() if lib.row_id == row_id), None)
