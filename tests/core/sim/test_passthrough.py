"""The pass-through detector on hand-made pose pairs (pure geometry, no simulation).

The rope: strand P (nodes 0-3, segments 0-2) runs along -y at x = -0.02 and crosses strand Q
(nodes 6-8, segments 6-7, along the x axis) at (-0.02, 0); a connector (nodes 3-6) joins them far
from both. Capsule radius 5 mm: touching strands' axes are 10 mm apart.
"""

from __future__ import annotations

import numpy as np

from core.sim.passthrough import Flip, PassThroughMonitor, crossing_flips

R = 0.005
CONTACT = 2 * R + 0.003
Q_Z = 3 * R  # Q lies on something (as on a strand), P crosses it 2 r above or below


def rope(*, p_z: float, p1_xy: tuple[float, float] = (0.01, 0.03), p_x: float = -0.02) -> np.ndarray:
    nodes = [
        (0.01, 0.05, p_z), (*p1_xy, p_z), (p_x, 0.01, p_z), (p_x, -0.03, p_z),  # P: segments 0, 1, 2
        (-0.2, -0.03, Q_Z), (-0.2, 0.0, Q_Z),  # connector
        (-0.04, 0.0, Q_Z), (0.0, 0.0, Q_Z), (0.04, 0.0, Q_Z),  # Q: segments 5 (joining), 6, 7
    ]
    return np.array(nodes, float)


def test_a_strand_moved_through_another_while_touching_is_a_flip() -> None:
    under, over = rope(p_z=Q_Z - 2 * R), rope(p_z=Q_Z + 2 * R)
    assert crossing_flips(under, over, contact_distance=CONTACT) == [Flip(2, 6)]
    assert crossing_flips(over, under, contact_distance=CONTACT) == [Flip(2, 6)]
    assert crossing_flips(under, under, contact_distance=CONTACT) == []


def test_strands_that_do_not_touch_are_not_judged() -> None:
    far_under, far_over = rope(p_z=Q_Z - 0.05), rope(p_z=Q_Z + 0.05)
    assert crossing_flips(far_under, far_over, contact_distance=CONTACT) == []


def test_a_crossing_sliding_onto_the_neighbouring_segment_is_matched() -> None:
    """P moves 2 mm in +x: its crossing with Q goes from Q's segment 6 to segment 7 (x = 0)."""
    before = rope(p_z=Q_Z - 2 * R, p_x=-0.001)
    assert crossing_flips(before, rope(p_z=Q_Z - 2 * R, p_x=0.001), contact_distance=CONTACT) == []
    assert crossing_flips(before, rope(p_z=Q_Z + 2 * R, p_x=0.001), contact_distance=CONTACT) == [Flip(2, 7)]


def test_a_node_swept_over_a_strand_next_to_a_crossing_under_it_is_not_a_flip() -> None:
    """P's node 1 (high up) sweeps across Q's segment 7: two new crossings with P over appear, one of
    them (segment 1 with 7) next to the old crossing (2 with 6, P under) in both indices -- but 3 cm
    away, so it is a new crossing, not the old one flipped."""
    def swept(y: float) -> np.ndarray:
        x = rope(p_z=Q_Z - 2 * R, p1_xy=(0.01, y))
        x[:2, 2] = Q_Z + 2 * R  # P's first two nodes lie on top of Q
        return x

    before, after = swept(0.004), swept(-0.004)
    assert crossing_flips(before, after, contact_distance=CONTACT) == []
    assert crossing_flips(before, after, contact_distance=CONTACT, match_distance=0.05) == [Flip(1, 7)]


def test_monitor_collects_flips_between_consecutive_steps() -> None:
    """The monitor turns capsule poses into nodes and compares each step with the one before."""
    from core.sim.state import state_from_nodes

    def poses(p_z: float) -> tuple[np.ndarray, np.ndarray]:
        keys = np.array([(0.0, 0.1, p_z), (0.0, -0.1, p_z), (-0.3, -0.1, Q_Z), (-0.3, 0.0, Q_Z), (0.2, 0.0, Q_Z)])
        dense = np.concatenate([np.linspace(a, b, 40, endpoint=False)
                                for a, b in zip(keys[:-1], keys[1:], strict=True)])
        s = state_from_nodes(np.concatenate([dense, keys[-1:]]), n_links=55, link_length=0.02, radius=R,
                             table_top=-1.0)
        return s.position_l3, s.quaternion_l4

    under, over = poses(Q_Z - 2 * R), poses(Q_Z + 2 * R)
    monitor = PassThroughMonitor(link_length=0.02, contact_distance=CONTACT)
    for step, (pos, quat) in enumerate([under, under, over, over], start=1):
        monitor(step, pos, quat)
    assert monitor.n_steps == 4
    assert [f.step for f in monitor.flips] == [3] and len(monitor.flips) == 1
    seeded = PassThroughMonitor(link_length=0.02, contact_distance=CONTACT, last_n3=monitor.last_n3)
    seeded(1, *under)  # the pose before the first step counts
    assert [f.step for f in seeded.flips] == [1]
