"""The files knotlab ships (demonstration libraries, benchmark state sets), found by name.

Every shipped file lives in ``core/data/``; ``data_path("overhand_library.h5")`` is its path.
"""

from __future__ import annotations

from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent / "data"


def data_path(name: str) -> Path:
    """Path of the shipped data file ``name``; FileNotFoundError naming what exists if it is missing."""
    path = DATA_DIR / name
    if not path.is_file():
        available = sorted(p.name for p in DATA_DIR.glob("*") if p.is_file() and not p.name.startswith("."))
        raise FileNotFoundError(f"no shipped data file {name!r} in {DATA_DIR}; available: {available}")
    return path
