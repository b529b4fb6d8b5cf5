"""Gripper trajectories: what a demonstration tells the two grippers to do.

Index letters: t = frame. A pose is a 4x4 homogeneous matrix of the gripper's *tool frame* in world
coordinates: origin at the point midway between the fingertips, z = approach direction (from the
palm towards the fingertips; -world z for a grasp from above), y = the axis the fingers close
along, x = y cross z.

Openings are the finger gap in metres. A gripper counts as closed below ``GRIPPER_THRESHOLD``.
Frames are ``FRAME_DT`` seconds apart; the simulator interpolates between them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

GripperName = Literal["l", "r"]
GRIPPERS: tuple[GripperName, GripperName] = ("l", "r")

GRIPPER_OPEN = 0.06
GRIPPER_CLOSED = 0.0
GRIPPER_THRESHOLD = 0.5 * (GRIPPER_OPEN + GRIPPER_CLOSED)
FRAME_DT = 1.0 / 60.0


@dataclass(frozen=True)
class GripperTrajectory:
    """One gripper's tool poses ``hmat_t44`` (T, 4, 4) and openings ``opening_t`` (T,)."""

    hmat_t44: np.ndarray
    opening_t: np.ndarray

    def __post_init__(self) -> None:
        hmat = np.asarray(self.hmat_t44, dtype=np.float64)
        opening = np.asarray(self.opening_t, dtype=np.float64)
        if hmat.ndim != 3 or hmat.shape[1:] != (4, 4):
            raise ValueError(f"hmat_t44 must have shape (T, 4, 4), got {hmat.shape}")
        if opening.shape != (hmat.shape[0],):
            raise ValueError(f"opening_t must have shape ({hmat.shape[0]},), got {opening.shape}")
        if not (np.all(np.isfinite(hmat)) and np.all(np.isfinite(opening))):
            raise ValueError("gripper trajectory contains NaN or inf")
        object.__setattr__(self, "hmat_t44", hmat)
        object.__setattr__(self, "opening_t", opening)

    def __len__(self) -> int:
        return int(self.hmat_t44.shape[0])

    @property
    def positions_t3(self) -> np.ndarray:
        return self.hmat_t44[:, :3, 3]

    @property
    def closed_t(self) -> np.ndarray:
        return self.opening_t < GRIPPER_THRESHOLD

    @classmethod
    def still(cls, hmat_44: np.ndarray, n_frames: int, opening: float = GRIPPER_OPEN) -> GripperTrajectory:
        """A gripper that holds one pose for ``n_frames`` frames."""
        return cls(np.repeat(np.asarray(hmat_44, float)[None], n_frames, axis=0), np.full(n_frames, opening))


@dataclass(frozen=True)
class BimanualTrajectory:
    """Both grippers over the same T frames."""

    l: GripperTrajectory
    r: GripperTrajectory

    def __post_init__(self) -> None:
        if len(self.l) != len(self.r):
            raise ValueError(f"left and right trajectories differ in length: {len(self.l)} != {len(self.r)}")
        if len(self.l) == 0:
            raise ValueError("a trajectory needs at least one frame")

    def __len__(self) -> int:
        return len(self.l)

    def gripper(self, name: GripperName) -> GripperTrajectory:
        return self.l if name == "l" else self.r

    @property
    def duration(self) -> float:
        return len(self) * FRAME_DT


def closing_indices(opening_t: np.ndarray, threshold: float = GRIPPER_THRESHOLD) -> np.ndarray:
    """Frames at which the gripper closes: the index *before* the opening drops below threshold."""
    closed_t = np.asarray(opening_t) < threshold
    return np.flatnonzero(~closed_t[:-1] & closed_t[1:])


def opening_indices(opening_t: np.ndarray, threshold: float = GRIPPER_THRESHOLD) -> np.ndarray:
    """Frames at which the gripper opens: the last closed index before the opening rises."""
    closed_t = np.asarray(opening_t) < threshold
    return np.flatnonzero(closed_t[:-1] & ~closed_t[1:])
