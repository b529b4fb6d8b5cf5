"""A tiny overhand library for learning tests: core.sim.scripted's four motions executed from a
straight rope, one segment each (demo0-seg00..03). Replaying seg00..03 from seg00's start ties the
knot (the overhand appears after seg02, "thread").

Import the fixture into a test module: ``from tests.core.tiny_library import tiny_library``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.demos import DemoLibrary, Segment, read_library, stored, write_library
from core.mdp import MDPParams, observe
from core.sim.state import RopeState
from core.trajectory import GRIPPERS, BimanualTrajectory, GripperTrajectory


def build_tiny_library(path: Path) -> DemoLibrary:
    from core.sim.scripted import OVERHAND_STEPS
    from core.sim.world import RopeWorld

    params = MDPParams()
    segments = []
    with RopeWorld(params.rope) as world:
        world.settle()
        state = world.state()
        for i, motion in enumerate(OVERHAND_STEPS):
            raw = motion(state.nodes())
            traj = BimanualTrajectory(**{g: GripperTrajectory(stored(raw.gripper(g).hmat_t44),
                                                               stored(raw.gripper(g).opening_t)) for g in GRIPPERS})
            segments.append(Segment(name=f"demo0-seg{i:02d}", task="overhand", step=i, demo=0, kind="demo", seed=0,
                                    cloud_n3=stored(observe(state, params)), rope_nodes_k3=state.nodes(),
                                    rope_state_l13=state.to_array(), trajectory=traj))
            world.reset(state)
            world.execute(traj)
            world.settle()
            state = world.state()
    write_library(DemoLibrary(task="overhand", segments=segments), path)
    return read_library(path)


@pytest.fixture(scope="session")
def tiny_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # One file per session, shared by every module that imports these fixtures.
    path = tmp_path_factory.getbasetemp() / "tiny_library.h5"
    if not path.exists():
        build_tiny_library(path)
    return path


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


__all__ = ["build_tiny_library", "np", "shifted", "start_of", "tiny_library", "tiny_library_path"]
