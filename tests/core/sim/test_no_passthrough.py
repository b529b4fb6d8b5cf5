"""A strand dragged into another one must go over it or push it, never through it."""

import numpy as np
import pytest

from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN
from core.knots import find_crossings
from core.sim.motions import MotionLimits, MotionPlan, top_down
from core.sim.params import OVERHAND_ROPE
from core.sim.world import RopeWorld

R = OVERHAND_ROPE.radius


def _hairpin() -> np.ndarray:
    """Strand A along y = 0 from x = -0.25 to 0.3, a U-turn, strand B back along y = 0.16."""
    a = np.stack([np.linspace(-0.25, 0.3, 56), np.zeros(56)], axis=1)
    t = np.linspace(-np.pi / 2, np.pi / 2, 26)[1:-1]
    u = np.stack([0.3 + 0.08 * np.cos(t), 0.08 + 0.08 * np.sin(t)], axis=1)
    b = np.stack([np.linspace(0.3, -0.4, 71), np.full(71, 0.16)], axis=1)
    xy = np.concatenate([a, u, b])
    return np.concatenate([xy, np.full((len(xy), 1), R)], axis=1)


@pytest.mark.parametrize("height", [0.015, 0.0], ids=["lifted", "table-level"])
def test_dragging_a_strand_across_a_pinned_one_never_passes_through(height: float) -> None:
    """Strand A is held down by one gripper right where the other drags strand B across it, with
    B's held point 1.5 cm above the table (the rest of B trails over A) or at table level, straight
    into A (B has to ride up or, blocked, slip out of the gripper). Either way B must never end up
    under A, and capsules must not overlap by more than a few millimetres."""
    with RopeWorld.from_nodes(OVERHAND_ROPE, _hairpin()) as w:
        w.settle()
        n = w.nodes()
        a_end, b_start = 27, 40  # strand A: segments 0..27, U-turn, strand B: 40..
        k_b = int(np.argmin(np.linalg.norm(n[:, :2] - [0.0, 0.16], axis=1)))
        k_a = int(np.argmin(np.linalg.norm(n[:, :2] - [0.0, 0.0], axis=1)))
        assert k_a < a_end and k_b > b_start
        plan = MotionPlan(top_down(n[k_a] + [0, 0, 0.05]), top_down(n[k_b] + [0, 0, 0.05]), MotionLimits(speed=0.1))
        plan.move("l", [top_down(n[k_a]), top_down(n[k_a], 0.0, GRIPPER_CLOSED, dwell=3)])
        p0 = n[k_b]
        path = [p0 + [0.0, -0.08, height], p0 + [0.0, -0.3, height]]
        plan.move("r", [top_down(p0), top_down(p0, 0.0, GRIPPER_CLOSED, dwell=3),
                        *(top_down(q, 0.0, GRIPPER_CLOSED) for q in path),
                        top_down(path[-1], 0.0, GRIPPER_OPEN, dwell=3)])
        res = w.execute(plan.trajectory(), record_every=1)
        w.settle()
        crossed = 0
        for nodes in [*res.nodes_fn3, w.nodes()]:
            for c in find_crossings(nodes):
                if c.i < a_end and c.j >= b_start:
                    assert c.over == c.j, "strand B went under strand A: it passed through"
                    crossed += 1
        d = res.diagnostics
        assert d.max_penetration < 3e-3 and not d.exploded, d
        if height > 0:
            assert crossed > 0 and not res.slips  # B was lifted over A
        else:
            assert crossed > 0 or res.slips  # over A, or pulled out of the gripper by A
