"""The files knotlab ships (demonstration libraries, benchmark state sets), found by name.

Every shipped file lives in ``core/data/``; ``data_path("overhand_library.h5")`` is its path. With the
environment variable ``KNOTLAB_DATA_DIR`` set, a file of that directory takes the place of the shipped
one of the same name: a task's data can be rebuilt there, file by file over several sessions
(``scripts/rebuild_from_library.sh``), while the shipped files and the tests that pin them stay as they
are. A task's grip comes with its library (``TaskSpec.gripper``), so the rebuilt files are made on the
new library's physics.
"""

from __future__ import annotations

import os
from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent / "data"
DATA_DIR_VARIABLE = "KNOTLAB_DATA_DIR"


def data_path(name: str) -> Path:
    """Path of the data file ``name``: in ``$KNOTLAB_DATA_DIR`` if it is there, else the shipped one;
    FileNotFoundError naming what exists if it is missing."""
    override = os.environ.get(DATA_DIR_VARIABLE)
    if override and (Path(override) / name).is_file():
        return Path(override) / name
    path = DATA_DIR / name
    if not path.is_file():
        available = sorted(p.name for p in DATA_DIR.glob("*") if p.is_file() and not p.name.startswith("."))
        raise FileNotFoundError(f"no shipped data file {name!r} in {DATA_DIR}; available: {available}")
    return path
