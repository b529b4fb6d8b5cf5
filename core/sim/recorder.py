"""What ``RopeWorld.execute`` records: frames of the rope and grippers, and the running diagnostics
(joint gaps, self-penetration, table contact, explosions) that its ``ExecutionResult`` reports.

Index letters: l = capsule, n = node (l + 1), g = gripper.
"""

from __future__ import annotations

import math

import numpy as np

from core.sim.geometry import capsule_ends, min_segment_pair_distance
from core.sim.params import RopeParams, TableParams
from core.sim.result import Diagnostics

EXPLODED_RADIUS = 10.0  # m from the origin: a capsule this far out means the simulation blew up


def nodes_on_table(nodes_n3: np.ndarray, table: TableParams, radius: float) -> bool:
    inside = (np.abs(nodes_n3[:, 0]) <= 0.5 * table.size_x) & (np.abs(nodes_n3[:, 1]) <= 0.5 * table.size_y)
    above = nodes_n3[:, 2] >= table.top - 2.0 * radius
    return bool(np.all(inside & above))


class ExecutionRecorder:
    """Collects recorded frames and running diagnostics during an execution."""

    def __init__(self, rope: RopeParams, table: TableParams) -> None:
        self.rope = rope
        self.table = table
        self.frames: list[int] = []
        self.nodes: list[np.ndarray] = []
        self.hmats: list[np.ndarray] = []
        self.openings: list[np.ndarray] = []
        self.max_gap = 0.0
        self.min_dist = math.inf
        self.min_pair = (-1, -1)
        self.min_frame = -1
        self.last_distance = math.inf
        self.contact_mode_frames = 0
        self.max_table_pen = 0.0
        self.fell = False
        self.exploded = False
        # axis distances beyond this are not measured (capsules that far apart cannot touch)
        self.distance_cap = 4.0 * rope.radius
        self.last_pos = np.zeros((0, 3))
        self.last_quat = np.zeros((0, 4))

    def frame(self, t: int, pos_l3: np.ndarray, quat_l4: np.ndarray, hmat_g44: np.ndarray, opening_g: np.ndarray,
              *, record: bool) -> bool:
        if not np.isfinite(pos_l3).all() or np.abs(pos_l3).max() > EXPLODED_RADIUS:
            self.exploded = True
            return False
        self.last_pos, self.last_quat = pos_l3, quat_l4
        ll = self.rope.link_length
        start_l3, end_l3 = capsule_ends(pos_l3, quat_l4, ll)
        if len(start_l3) > 1:
            gap_l3 = end_l3[:-1] - start_l3[1:]
            self.max_gap = max(self.max_gap, float(np.sqrt((gap_l3 * gap_l3).sum(axis=1).max())))
        d, pair = min_segment_pair_distance(start_l3, end_l3, cap=self.distance_cap, link_length=ll)
        self.last_distance = d
        if d < self.min_dist:
            self.min_dist, self.min_pair, self.min_frame = d, pair, t
        zmin = min(float(start_l3[:, 2].min()), float(end_l3[:, 2].min()))
        self.max_table_pen = max(self.max_table_pen, self.table.top + self.rope.radius - zmin)
        if zmin < self.table.top - 2.0 * self.rope.radius:
            self.fell = True
        if record:
            nodes = np.concatenate([start_l3[:1], 0.5 * (end_l3[:-1] + start_l3[1:]), end_l3[-1:]], axis=0)
            self.frames.append(t)
            self.nodes.append(nodes)
            self.hmats.append(np.array(hmat_g44))
            self.openings.append(np.array(opening_g))
        return True

    def diagnostics(self, final_nodes: np.ndarray) -> Diagnostics:
        outside = not bool(np.all((np.abs(final_nodes[:, 0]) <= 0.5 * self.table.size_x)
                                  & (np.abs(final_nodes[:, 1]) <= 0.5 * self.table.size_y)))
        return Diagnostics(
            max_joint_gap=self.max_gap,
            max_penetration=max(0.0, 2.0 * self.rope.radius - self.min_dist),
            min_capsule_distance=self.min_dist,
            closest_pair=self.min_pair,
            closest_frame=self.min_frame,
            contact_mode_frames=self.contact_mode_frames,
            max_table_penetration=max(0.0, self.max_table_pen),
            left_table=self.fell or outside,
            exploded=self.exploded,
        )
