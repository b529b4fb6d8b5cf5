"""A tiny overhand library for tests: tests/scripted_overhand.py's four motions executed from a settled
straight rope, one segment each (``SEGMENTS`` = demo0-seg00..03). Replaying them in order from
demo0-seg00's start state ties the knot (the overhand appears after seg02, "thread").

Each segment is executed as the app and the benchmark execute it (``Transition``: registered onto
its own cloud, transferred), and its outcome is the next segment's start. So a replay of the chain
on the machine that built the library reproduces it exactly: the chain's steps are near-identity
transfers whose outcome can differ by ~0.1 m from an untransferred execution's, and a test of the
chain must not depend on how a CPU rounds that divergence.

Built once per test session by the ``tiny_library_path`` fixture of tests/conftest.py (~25 s).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from core.benchmark.mdp import MDPParams, Transition, observe
from core.demos.library import DemoLibrary, Segment, read_library, stored, write_library
from core.demos.trajectory import GRIPPERS, BimanualTrajectory, GripperTrajectory

SEGMENTS = [f"demo0-seg{i:02d}" for i in range(4)]

def build_tiny_library(path: Path) -> DemoLibrary:
    from tests.scripted_overhand import OVERHAND_STEPS

    params = replace(MDPParams(), pull=None)  # the next start only: no pull test
    segments = []
    with Transition(params) as transition:
        world = transition.world()
        world.settle()
        state = world.state()
        for i, motion in enumerate(OVERHAND_STEPS):
            raw = motion(state.nodes())
            traj = BimanualTrajectory(**{g: GripperTrajectory(stored(raw.gripper(g).hmat_t44),
                                                               stored(raw.gripper(g).opening_t)) for g in GRIPPERS})
            segment = Segment(name=f"demo0-seg{i:02d}", task="overhand", step=i, demo=0, kind="demo", seed=0,
                              cloud_n3=stored(observe(state, params)), rope_nodes_k3=state.nodes(),
                              rope_state_l13=state.to_array(), trajectory=traj)
            segments.append(segment)
            state = transition(state, segment).next_state
    write_library(DemoLibrary(task="overhand", segments=segments), path)
    return read_library(path)
