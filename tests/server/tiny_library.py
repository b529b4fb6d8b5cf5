"""A four-segment overhand library for server tests: the scripted recipe of core/sim/scripted.py
(apex, cross, thread, tighten) executed from a straight rope, each motion recorded as segment
demo0-seg00..03 with its start state and observed cloud. Committing seg00..seg03 in order from
demo0-seg00's start state ties the knot (core.mdp reproduces the recording closely enough)."""

from __future__ import annotations

from pathlib import Path

from core.demos import DemoLibrary, Segment, stored, write_library
from core.sim.params import OVERHAND_ROPE
from core.sim.scripted import OVERHAND_STEPS
from core.trajectory import BimanualTrajectory, GripperTrajectory

SEGMENTS = [f"demo0-seg{i:02d}" for i in range(4)]


def _as_stored(traj: BimanualTrajectory) -> BimanualTrajectory:
    return BimanualTrajectory(
        l=GripperTrajectory(stored(traj.l.hmat_t44), stored(traj.l.opening_t)),
        r=GripperTrajectory(stored(traj.r.hmat_t44), stored(traj.r.opening_t)),
    )


def build_tiny_library(path: Path) -> Path:
    from core.sim.world import RopeWorld

    segments = []
    with RopeWorld(OVERHAND_ROPE) as world:
        for i, motion in enumerate(OVERHAND_STEPS):
            state = world.state()
            traj = _as_stored(motion(state.nodes()))
            segments.append(Segment(
                name=SEGMENTS[i], task="overhand", step=i, demo=0, kind="demo", seed=0,
                cloud_n3=stored(world.observe()), rope_nodes_k3=state.nodes(), rope_state_l13=state.to_array(),
                trajectory=traj,
            ))
            world.reset(state)
            world.execute(traj, record_every=4)
            world.settle()
    write_library(DemoLibrary(task="overhand", segments=segments, generator={"recipe": "core.sim.scripted"}), path)
    return path
