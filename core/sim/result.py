"""What happened when a world executed a bimanual trajectory.

Index letters: f = recorded frame, n = rope node, g = gripper (0 = "l", 1 = "r"), t = trajectory frame.
Frames are recorded every ``record_every`` trajectory frames plus always the first and the last one;
``frame_index_f`` says which trajectory frames they are.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.demos.trajectory import GripperName
from core.sim.state import RopeState


@dataclass(frozen=True)
class GraspEvent:
    """A closing of gripper ``gripper`` at trajectory frame ``frame`` (the last open frame).

    ``capsules`` are the indices of the capsules attached; none means a misgrasp.
    """

    gripper: GripperName
    frame: int
    capsules: tuple[int, ...]

    @property
    def misgrasp(self) -> bool:
        return len(self.capsules) == 0


@dataclass(frozen=True)
class SlipEvent:
    """Capsule ``capsule`` was pulled out of gripper ``gripper`` at trajectory frame ``frame``
    (it lagged more than ``GripperParams.slip_distance`` behind its hold)."""

    gripper: GripperName
    frame: int
    capsule: int


@dataclass(frozen=True)
class Diagnostics:
    """Physics quality over all frames of an execution (metres).

    ``max_joint_gap``: largest distance between touching capsule ends (0 for a perfect chain).
    ``max_penetration``: largest overlap ``2 r - d`` of two non-neighbour capsules (d = axis distance).
    ``min_capsule_distance``: smallest non-neighbour axis distance seen (>= 2 r means no overlap;
    distances above 4 r are not measured and reported as 4 r), attained by capsules
    ``closest_pair`` at trajectory frame ``closest_frame`` ((-1, -1) and -1 if none was that close).
    ``max_table_penetration``: how far a node sank below ``table top + radius``.
    ``left_table``: a node fell below the table top by more than two radii (over the edge) at any
    frame, or lay outside the table's rectangle at the end.
    ``exploded``: NaN or a node further than 10 m from the origin; the execution was stopped there.
    """

    max_joint_gap: float
    max_penetration: float
    min_capsule_distance: float
    max_table_penetration: float
    left_table: bool
    exploded: bool
    closest_pair: tuple[int, int] = (-1, -1)
    closest_frame: int = -1
    contact_mode_frames: int = 0  # frames simulated with the contact-mode solver settings


@dataclass(frozen=True)
class ExecutionResult:
    grasps: tuple[GraspEvent, ...]
    slips: tuple[SlipEvent, ...]
    frame_index_f: np.ndarray  # (F,) int
    nodes_fn3: np.ndarray  # (F, L + 1, 3)
    hmat_fg44: np.ndarray  # (F, 2, 4, 4) tool frames of the "l" and "r" grippers
    opening_fg: np.ndarray  # (F, 2)
    diagnostics: Diagnostics
    final_state: RopeState
    n_steps: int  # physics steps taken
    held_at_end: tuple[GripperName, ...] = field(default=())  # grippers still closed on rope at the end

    @property
    def misgrasp(self) -> bool:
        """Did any closing of either gripper catch no rope?"""
        return any(g.misgrasp for g in self.grasps)

    def misgrasps(self, gripper: GripperName | None = None) -> list[GraspEvent]:
        return [g for g in self.grasps if g.misgrasp and (gripper is None or g.gripper == gripper)]

    @property
    def final_nodes(self) -> np.ndarray:
        return self.final_state.nodes()
