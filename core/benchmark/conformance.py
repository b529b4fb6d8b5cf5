"""A conformance check for a registered task, in the spirit of Gymnasium's environment checker.

``check_task(name)`` raises ``AssertionError`` naming the first broken promise of the task in
``core.benchmark.tasks.TASKS``:

1. Seeded start states reproduce: two builds of a small state set from one seed agree to 1e-9 m
   (bit-equal on one machine; across CPUs the last bits differ, docs/results/README.md), have no
   crossing, lie on the table and have the rope's shape (L, 13).
2. The shipped library loads: every segment is of this task, its rope state is (L, 13), its cloud
   (n, 3) with ``min_cloud_points <= n``, its trajectory has frames for both grippers.
3. Observations have the documented shapes: ``observe`` gives a finite (n, 3) cloud on the table.
4. The first demonstration replays: each segment, executed from its recorded start state, does not
   fail, and the last one ties the goal knot as the task judges it (``Outcome.reached``: the pull test).
"""

from __future__ import annotations

import numpy as np

from core.benchmark.mdp import MDPParams, execute_trajectory, observe
from core.benchmark.tasks import TASKS, build_state_set
from core.demos.library import read_library
from core.knots import crossing_count
from core.sim.state import STATE_COLUMNS, RopeState

STATE_TOLERANCE = 1e-9


def check_task(name: str, *, n_states: int = 1, seed: int = 12345) -> None:
    """Check every promise of task ``name`` (module docstring); AssertionError on the first broken one."""
    from core.datasets import data_path
    from core.sim.world import RopeWorld

    spec = TASKS[name]
    rope = spec.rope
    mdp = MDPParams(rope=rope, gripper=spec.gripper, goal=spec.goal, pull=spec.pull)
    library = read_library(data_path(spec.library_file))
    assert library.task == name and len(library) > 0, f"{name}: the library holds {library.task!r} segments"
    for seg in library:
        assert seg.task == name, f"{seg.name}: task {seg.task!r}"
        assert seg.rope_state_l13.shape == (rope.n_links, STATE_COLUMNS), f"{seg.name}: {seg.rope_state_l13.shape}"
        assert seg.cloud_n3.ndim == 2 and seg.cloud_n3.shape[1] == 3, f"{seg.name}: cloud {seg.cloud_n3.shape}"
        assert len(seg.cloud_n3) >= mdp.min_cloud_points, f"{seg.name}: {len(seg.cloud_n3)} cloud points"
        for g in ("l", "r"):
            assert len(seg.trajectory.gripper(g).hmat_t44) == len(seg.trajectory) > 0, f"{seg.name}: gripper {g}"

    with RopeWorld(rope, gripper=spec.gripper) as world:
        a = build_state_set(name, seed, n_states, library=library, world=world)
        b = build_state_set(name, seed, n_states, library=library, world=world)
        for s, (x, y) in enumerate(zip(a.states, b.states, strict=True)):
            assert x.to_array().shape == (rope.n_links, STATE_COLUMNS), f"{name} state {s}: shape"
            difference = float(np.max(np.abs(x.to_array() - y.to_array())))
            assert difference < STATE_TOLERANCE, f"{name} state {s} from seed {seed} differs by {difference:g}"
            assert crossing_count(x.nodes()) == 0, f"{name} state {s} has crossings"
            cloud = observe(x, mdp)
            assert cloud.ndim == 2 and cloud.shape[1] == 3 and len(cloud) >= mdp.min_cloud_points, cloud.shape
            assert np.all(np.isfinite(cloud)) and np.all(cloud[:, 2] >= -1e-6), f"{name} state {s}: cloud off table"

        first = sorted((s for s in library if s.kind == "demo" and s.demo == library[0].demo), key=lambda s: s.step)
        outcome = None
        for seg in first:
            start = RopeState.from_array(seg.rope_state_l13, link_length=rope.link_length)
            outcome = execute_trajectory(world, start, seg.trajectory, params=mdp, action=seg.name)
            assert outcome.failure is None, f"{seg.name} replayed: {outcome.failure}"
        assert outcome is not None and outcome.reached(spec.goal), (
            f"{first[-1].name} replayed: loose {outcome.knot if outcome else None}, pulled "
            f"{outcome.pulled.reason if outcome is not None and outcome.pulled is not None else 'not tested'}")


__all__ = ["check_task"]
