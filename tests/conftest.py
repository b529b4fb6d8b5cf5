"""Shared test setup: make the repository importable without installation."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="session")
def tiny_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The four-segment overhand library of tests/tiny_library.py, built once per session."""
    from tests.tiny_library import build_tiny_library

    path = tmp_path_factory.getbasetemp() / "tiny_library.h5"
    if not path.exists():
        build_tiny_library(path)
    return path
