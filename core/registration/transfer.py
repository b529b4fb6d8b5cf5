"""Trajectory transfer: warp a demonstration's gripper trajectories through a registration.

Poses go through the forward warp f (demo -> scene): positions p -> f(p), rotations R -> J_f(p) R
re-orthonormalised keeping the approach axis z (``core.registration.tps.orthonormalize_rotations``, docs/design.md §6).
Openings are copied unchanged. The warped trajectory is checked against the table (tool point below
``min_tool_z``) and against the grippers' workspace box.

Index letters: t = frame, k = event / closing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from core.demos.trajectory import (
    GRIPPER_THRESHOLD,
    GRIPPERS,
    BimanualTrajectory,
    GripperName,
    GripperTrajectory,
    closing_indices,
    opening_indices,
)


class Warp(Protocol):
    """What trajectory transfer needs from a warp (a ``tps.TPS`` or a ``registrar.Registration``)."""

    def transform_points(self, x_ma: np.ndarray) -> np.ndarray: ...

    def transform_hmats(self, hmat_t44: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class TransferParams:
    """Feasibility checks for a transferred trajectory (metres, world frame).

    ``min_tool_z``: lowest allowed tool-point height; the table top is z = 0 and the tool point is
    midway between the fingertips, so a tool point below ``min_tool_z`` drives the fingers into the table.
    ``workspace_min`` / ``workspace_max``: the box the floating grippers can reach.
    ``threshold``: opening below which a gripper counts as closed.
    """

    min_tool_z: float = 0.0
    workspace_min: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    workspace_max: tuple[float, float, float] = (1.0, 1.0, 1.0)
    threshold: float = GRIPPER_THRESHOLD

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValueError(f"workspace box must have workspace_min < workspace_max, got {lo} and {hi}")


@dataclass(frozen=True, eq=False)
class TransferResult:
    """A warped trajectory with its closing poses and feasibility flags.

    ``closing_poses[g]`` (k, 4, 4): warped tool poses at gripper g's closing events.
    ``below_table`` / ``out_of_reach``: some frame of some gripper violates ``TransferParams``.
    """

    trajectory: BimanualTrajectory
    closing_poses: dict[GripperName, np.ndarray]
    below_table: bool
    out_of_reach: bool
    min_tool_z: float

    @property
    def feasible(self) -> bool:
        return not (self.below_table or self.out_of_reach)


def split_at_gripper_events(
    traj: BimanualTrajectory, *, threshold: float = GRIPPER_THRESHOLD
) -> list[tuple[int, int]]:
    """Half-open frame ranges ``(start, stop)`` covering the trajectory, cut after every frame at which
    either gripper closes or opens (``core.demos.trajectory.closing_indices`` / ``opening_indices``)."""
    cuts: set[int] = set()
    for name in GRIPPERS:
        opening_t = traj.gripper(name).opening_t
        cuts.update(int(i) + 1 for i in closing_indices(opening_t, threshold))
        cuts.update(int(i) + 1 for i in opening_indices(opening_t, threshold))
    bounds = [0, *sorted(cuts), len(traj)]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def closing_poses(
    traj: BimanualTrajectory, gripper: GripperName, *, threshold: float = GRIPPER_THRESHOLD
) -> np.ndarray:
    """Tool poses (k, 4, 4) of ``gripper`` at its closing events (the frame before it closes)."""
    arm = traj.gripper(gripper)
    return arm.hmat_t44[closing_indices(arm.opening_t, threshold)]


def closing_positions(
    traj: BimanualTrajectory,
    *,
    which: Literal["first", "last"] = "first",
    threshold: float = GRIPPER_THRESHOLD,
) -> dict[GripperName, np.ndarray | None]:
    """Tool position (3,) of each gripper at its first (or last) closing; None if it never closes.

    Applied to a transferred trajectory this gives the warped grasp points used by the end-effector
    feature (docs/design.md §7; the original code used the last closing, the paper the first).
    """
    out: dict[GripperName, np.ndarray | None] = {}
    for name in GRIPPERS:
        poses = closing_poses(traj, name, threshold=threshold)
        out[name] = None if len(poses) == 0 else poses[0 if which == "first" else -1, :3, 3].copy()
    return out


def warped_closing_positions(
    traj: BimanualTrajectory,
    warp: Warp,
    *,
    which: Literal["first", "last"] = "first",
    threshold: float = GRIPPER_THRESHOLD,
) -> dict[GripperName, np.ndarray | None]:
    """Where ``warp`` puts each gripper's first (or last) closing position of the *demo* trajectory
    (3,), None if the gripper never closes. Same as ``closing_positions`` of the transferred trajectory,
    without warping every frame (for the end-effector feature over a whole library)."""
    out: dict[GripperName, np.ndarray | None] = {}
    for name, pos in closing_positions(traj, which=which, threshold=threshold).items():
        out[name] = None if pos is None else np.asarray(warp.transform_points(pos[None]), dtype=np.float64)[0]
    return out


def transfer_trajectory(
    traj: BimanualTrajectory, warp: Warp, *, params: TransferParams | None = None
) -> TransferResult:
    """Warp both grippers' tool poses through ``warp`` and check the result against ``params``."""
    params = TransferParams() if params is None else params
    lo, hi = np.asarray(params.workspace_min, float), np.asarray(params.workspace_max, float)
    arms: dict[GripperName, GripperTrajectory] = {}
    below = reach = False
    min_z = np.inf
    for name in GRIPPERS:
        arm = traj.gripper(name)
        hmat_t44 = np.asarray(warp.transform_hmats(arm.hmat_t44), dtype=np.float64)
        if hmat_t44.shape != arm.hmat_t44.shape or not np.all(np.isfinite(hmat_t44)):
            raise ValueError(f"warp returned invalid poses for gripper {name!r}")
        arms[name] = GripperTrajectory(hmat_t44, arm.opening_t.copy())
        pos_t3 = hmat_t44[:, :3, 3]
        min_z = min(min_z, float(pos_t3[:, 2].min()))
        below |= bool(np.any(pos_t3[:, 2] < params.min_tool_z))
        reach |= bool(np.any((pos_t3 < lo) | (pos_t3 > hi)))
    warped = BimanualTrajectory(l=arms["l"], r=arms["r"])
    poses = {name: closing_poses(warped, name, threshold=params.threshold) for name in GRIPPERS}
    return TransferResult(warped, poses, below, reach, min_z)
