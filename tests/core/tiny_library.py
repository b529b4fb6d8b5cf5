"""Fixtures and helpers for learning tests on the tiny overhand library (tests/tiny_library.py).

Import the fixture into a test module: ``from tests.core.tiny_library import tiny_library``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams
from core.demos.library import DemoLibrary, read_library
from core.sim.state import RopeState
from tests.tiny_library import build_tiny_library


@pytest.fixture(scope="session")
def tiny_library(tiny_library_path: Path) -> DemoLibrary:
    return read_library(tiny_library_path)


def start_of(library: DemoLibrary, k: int) -> RopeState:
    return RopeState.from_array(library[k].rope_state_l13, link_length=MDPParams().rope.link_length)


def shifted(state: RopeState, dx: float, dy: float) -> RopeState:
    """The state moved rigidly on the table (a different state with a similar cloud)."""
    a = state.to_array().copy()
    a[:, 0] += dx
    a[:, 1] += dy
    return RopeState.from_array(a, link_length=state.link_length)


__all__ = ["build_tiny_library", "np", "shifted", "start_of", "tiny_library"]
