"""The demonstration libraries this server labels against, one per task, loaded once at start.

Each loaded library gets a ``libraries`` row (name ``{file stem}@{sha256[:12]}``: the same file
content is the same row across restarts, a changed file is a new one) and a cheap-registration
``BatchRegistrar`` over its clouds, built once per process; ``rank(cloud)`` orders the whole
library by registration cost in one call.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from core.datasets import DATA_DIR
from core.demos.library import DemoLibrary, read_library
from core.registration.registrar import CHEAP, COMPONENT_NAMES, BatchRegistrar
from db.models import Library
from server.labeling.tasks import known_tasks

log = logging.getLogger(__name__)


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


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
    return tuple((task, str(DATA_DIR / f"{task}_library.h5")) for task in known_tasks())


def component_dict(components_4: np.ndarray) -> dict[str, float]:
    return {name: float(value) for name, value in zip(COMPONENT_NAMES, components_4, strict=True)}


class LibraryRegistry:
    """task -> loaded library, and task -> why it is missing."""

    def __init__(self) -> None:
        self.loaded: dict[str, LoadedLibrary] = {}
        self.missing: dict[str, str] = {}

    @classmethod
    def load(cls, paths: Sequence[tuple[str, str]], session_factory: sessionmaker[Session]) -> LibraryRegistry:
        registry = cls()
        for task, raw_path in paths:
            path = Path(raw_path).expanduser().resolve()
            if not path.is_file():
                registry.missing[task] = (
                    f"no demonstration library for task {task!r}: {path} does not exist (build it, or point "
                    "KNOTLAB_LIBRARY_PATHS at one)"
                )
                continue
            try:
                library = read_library(path)
            except (OSError, ValueError, KeyError) as error:
                registry.missing[task] = f"the {task!r} library {path} cannot be read: {error}"
                continue
            if library.task != task:
                registry.missing[task] = f"{path} is a library for task {library.task!r}, not {task!r}"
                continue
            digest = sha256_of(path)
            name = f"{path.stem}@{digest[:12]}"
            with session_factory() as session:
                row = session.scalar(select(Library).where(Library.name == name))
                if row is None:
                    row = Library(name=name, task=task, path=str(path), sha256=digest,
                                  n_segments=len(library), segment_names=library.names)
                    session.add(row)
                    session.commit()
                row_id = row.id
            registry.loaded[task] = LoadedLibrary(task, path, digest, library, row_id, name)
            log.info("library %s: %d segments for task %s", name, len(library), task)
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
