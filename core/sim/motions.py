"""Building gripper trajectories from waypoints (pure numpy, no pybullet).

Index letters: t = trajectory frame (``FRAME_DT`` apart). A ``Waypoint`` is a tool pose (position,
xyzw quaternion) plus a finger opening. Between waypoints, position is interpolated linearly,
orientation by slerp and opening linearly, all with the same time profile; each segment lasts long
enough that no limit in ``MotionLimits`` is exceeded. ``MotionPlan`` strings moves of both grippers
into a ``BimanualTrajectory``: a phase moves one or both grippers (both start together and the phase
ends when the slower one arrives; the other holds its pose).

Typical use (the scripted teacher builds on this)::

    plan = MotionPlan(park("l"), park("r"))
    plan.move("r", pick_and_place(pick_xyz, place_xyz, pick_yaw=a, place_yaw=b))
    traj = plan.trajectory()
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from core.demos.trajectory import (
    FRAME_DT,
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    GRIPPERS,
    BimanualTrajectory,
    GripperName,
    GripperTrajectory,
)
from core.sim.geometry import matrix_to_quat, quat_to_matrix, rotation_angle, slerp

Profile = Literal["linear", "smooth"]


@dataclass(frozen=True)
class Waypoint:
    """Tool frame position (3,), orientation (4,) xyzw, opening (m); ``dwell`` frames are held after
    arriving (e.g. to let the fingers close)."""

    position: np.ndarray
    quaternion: np.ndarray
    opening: float = GRIPPER_OPEN
    dwell: int = 0

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=np.float64).reshape(-1)
        quat = np.asarray(self.quaternion, dtype=np.float64).reshape(-1)
        if pos.shape != (3,) or quat.shape != (4,):
            raise ValueError(f"position must have 3 and quaternion 4 entries, got {pos.shape}, {quat.shape}")
        norm = float(np.linalg.norm(quat))
        if not np.isfinite(norm) or norm < 1e-9 or not np.all(np.isfinite(pos)):
            raise ValueError("waypoint position/quaternion must be finite, quaternion non-zero")
        if self.dwell < 0:
            raise ValueError(f"dwell must be >= 0, got {self.dwell}")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "quaternion", quat / norm)
        object.__setattr__(self, "opening", float(self.opening))

    @property
    def hmat(self) -> np.ndarray:
        h = np.eye(4)
        h[:3, :3] = quat_to_matrix(self.quaternion[None])[0]
        h[:3, 3] = self.position
        return h

    @classmethod
    def from_hmat(cls, hmat_44: np.ndarray, opening: float = GRIPPER_OPEN, dwell: int = 0) -> Waypoint:
        h = np.asarray(hmat_44, float)
        return cls(h[:3, 3], matrix_to_quat(h[None, :3, :3])[0], opening, dwell)

    def moved(self, position: np.ndarray | None = None, *, opening: float | None = None,
              dwell: int = 0, quaternion: np.ndarray | None = None) -> Waypoint:
        """A copy with some fields replaced (dwell defaults to 0)."""
        return replace(
            self,
            position=self.position if position is None else np.asarray(position, float),
            quaternion=self.quaternion if quaternion is None else np.asarray(quaternion, float),
            opening=self.opening if opening is None else opening,
            dwell=dwell,
        )


@dataclass(frozen=True)
class MotionLimits:
    speed: float = 0.15  # m/s, peak tool speed
    angular_speed: float = 1.5  # rad/s
    opening_speed: float = 0.12  # m/s of finger gap: open <-> closed in 0.5 s
    min_frames: int = 1
    profile: Profile = "smooth"  # "smooth": zero speed at every waypoint (cubic ease in/out)

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.angular_speed > 0 and self.opening_speed > 0) or self.min_frames < 1:
            raise ValueError("speeds must be positive and min_frames >= 1")


DEFAULT_LIMITS = MotionLimits()


def top_down_quat(yaw: float = 0.0) -> np.ndarray:
    """Tool orientation for a grasp from above: z = -world z (approach downwards), x = horizontal at
    angle ``yaw`` from world x, so the fingers close along y = (sin yaw, -cos yaw, 0). A rope running
    along direction ``yaw`` is grasped across."""
    c, s = np.cos(yaw), np.sin(yaw)
    x = np.array([c, s, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    return matrix_to_quat(np.stack([x, y, z], axis=1)[None])[0]


def top_down(position: Sequence[float] | np.ndarray, yaw: float = 0.0, opening: float = GRIPPER_OPEN,
             dwell: int = 0) -> Waypoint:
    """A waypoint with the tool above/at ``position`` pointing down (see ``top_down_quat``)."""
    return Waypoint(np.asarray(position, float), top_down_quat(yaw), opening, dwell)


PARK_POSITIONS: dict[GripperName, tuple[float, float, float]] = {"l": (-0.35, 0.45, 0.35), "r": (0.35, 0.45, 0.35)}


def park(gripper: GripperName) -> Waypoint:
    """An open gripper well above the table, out of the way of the rope."""
    return top_down(PARK_POSITIONS[gripper], 0.0, GRIPPER_OPEN)


def segment_frames(a: Waypoint, b: Waypoint, limits: MotionLimits = DEFAULT_LIMITS) -> int:
    """Number of frames a move from ``a`` to ``b`` takes under ``limits``."""
    peak = 1.5 if limits.profile == "smooth" else 1.0  # peak/mean speed of the time profile
    dur = max(
        float(np.linalg.norm(b.position - a.position)) / limits.speed,
        rotation_angle(a.quaternion, b.quaternion) / limits.angular_speed,
        abs(b.opening - a.opening) / limits.opening_speed,
    )
    return max(limits.min_frames, int(np.ceil(peak * dur / FRAME_DT - 1e-9)))


def _profile(u: np.ndarray, profile: Profile) -> np.ndarray:
    return u if profile == "linear" else u * u * (3.0 - 2.0 * u)


def interpolate(a: Waypoint, b: Waypoint, n_frames: int, profile: Profile = "smooth") -> tuple[np.ndarray, np.ndarray]:
    """Frames 1..n of the move a -> b: hmats (n, 4, 4) and openings (n,). Frame n is exactly b."""
    u = _profile(np.arange(1, n_frames + 1) / n_frames, profile)
    pos = a.position[None] + u[:, None] * (b.position - a.position)[None]
    quat = slerp(a.quaternion, b.quaternion, u)
    hmat = np.tile(np.eye(4), (n_frames, 1, 1))
    hmat[:, :3, :3] = quat_to_matrix(quat)
    hmat[:, :3, 3] = pos
    opening = a.opening + u * (b.opening - a.opening)
    return hmat, opening


def gripper_path(start: Waypoint, waypoints: Sequence[Waypoint],
                 limits: MotionLimits = DEFAULT_LIMITS) -> tuple[np.ndarray, np.ndarray]:
    """Frames after ``start`` visiting ``waypoints`` in order: hmats (T, 4, 4), openings (T,).
    The start frame itself is not included (T may be 0)."""
    hm: list[np.ndarray] = []
    op: list[np.ndarray] = []
    cur = start
    for wp in waypoints:
        n = segment_frames(cur, wp, limits)
        h, o = interpolate(cur, wp, n, limits.profile)
        hm.append(h)
        op.append(o)
        if wp.dwell:
            hm.append(np.repeat(h[-1:], wp.dwell, axis=0))
            op.append(np.repeat(o[-1:], wp.dwell))
        cur = wp
    if not hm:
        return np.zeros((0, 4, 4)), np.zeros(0)
    return np.concatenate(hm), np.concatenate(op)


def pick_and_place(
    pick: Sequence[float] | np.ndarray,
    place: Sequence[float] | np.ndarray,
    *,
    pick_yaw: float = 0.0,
    place_yaw: float | None = None,
    lift: float = 0.08,
    approach: float = 0.06,
    close_dwell: int = 6,
    open_dwell: int = 6,
    retreat: float = 0.1,
) -> list[Waypoint]:
    """Waypoints for: approach ``approach`` above ``pick`` (open), descend to it, close, rise to
    ``lift`` above the table... more exactly to max(pick z, place z) + ``lift``, travel above
    ``place`` (turning to ``place_yaw``), descend, open, retreat ``retreat`` upwards.

    ``pick``/``place`` are tool-frame origins (the point midway between the fingertips), typically a
    rope node position.
    """
    pick_p = np.asarray(pick, float)
    place_p = np.asarray(place, float)
    place_yaw = pick_yaw if place_yaw is None else place_yaw
    travel_z = max(pick_p[2], place_p[2]) + lift
    up = np.array([0.0, 0.0, 1.0])
    return [
        top_down(pick_p + approach * up, pick_yaw, GRIPPER_OPEN),
        top_down(pick_p, pick_yaw, GRIPPER_OPEN),
        top_down(pick_p, pick_yaw, GRIPPER_CLOSED, dwell=close_dwell),
        top_down([pick_p[0], pick_p[1], travel_z], pick_yaw, GRIPPER_CLOSED),
        top_down([place_p[0], place_p[1], travel_z], place_yaw, GRIPPER_CLOSED),
        top_down(place_p, place_yaw, GRIPPER_CLOSED),
        top_down(place_p, place_yaw, GRIPPER_OPEN, dwell=open_dwell),
        top_down(place_p + retreat * up, place_yaw, GRIPPER_OPEN),
    ]


class MotionPlan:
    """Accumulates phases of bimanual motion, starting from the given gripper waypoints."""

    def __init__(self, l_start: Waypoint, r_start: Waypoint, limits: MotionLimits = DEFAULT_LIMITS) -> None:
        self.limits = limits
        self._current: dict[GripperName, Waypoint] = {"l": l_start, "r": r_start}
        self._hmat: dict[GripperName, list[np.ndarray]] = {g: [self._current[g].hmat[None]] for g in GRIPPERS}
        self._opening: dict[GripperName, list[np.ndarray]] = {
            g: [np.array([self._current[g].opening])] for g in GRIPPERS
        }

    def current(self, gripper: GripperName) -> Waypoint:
        return self._current[gripper]

    @property
    def n_frames(self) -> int:
        return sum(len(o) for o in self._opening["l"])

    def move(self, gripper: GripperName, waypoints: Sequence[Waypoint], *,
             limits: MotionLimits | None = None) -> MotionPlan:
        """One gripper visits ``waypoints`` while the other holds still."""
        if gripper == "l":
            return self.move_both(l=waypoints, r=(), limits=limits)
        return self.move_both(l=(), r=waypoints, limits=limits)

    def move_both(self, *, l: Sequence[Waypoint] = (), r: Sequence[Waypoint] = (),
                  limits: MotionLimits | None = None) -> MotionPlan:
        """Both grippers start together; the phase lasts until the slower one has arrived."""
        lim = self.limits if limits is None else limits
        moves: dict[GripperName, Sequence[Waypoint]] = {"l": l, "r": r}
        paths = {g: gripper_path(self._current[g], moves[g], lim) for g in GRIPPERS}
        n = max(len(paths["l"][1]), len(paths["r"][1]))
        for g in GRIPPERS:
            wps = moves[g]
            h, o = paths[g]
            if len(o) < n:  # hold the last pose
                last_h = h[-1:] if len(o) else self._current[g].hmat[None]
                last_o = o[-1:] if len(o) else np.array([self._current[g].opening])
                h = np.concatenate([h, np.repeat(last_h, n - len(o), axis=0)])
                o = np.concatenate([o, np.repeat(last_o, n - len(o))])
            self._hmat[g].append(h)
            self._opening[g].append(o)
            if wps:
                self._current[g] = wps[-1]
        return self

    def hold(self, n_frames: int) -> MotionPlan:
        """Both grippers keep still for ``n_frames`` frames."""
        for g in GRIPPERS:
            self._hmat[g].append(np.repeat(self._current[g].hmat[None], n_frames, axis=0))
            self._opening[g].append(np.full(n_frames, self._current[g].opening))
        return self

    def trajectory(self) -> BimanualTrajectory:
        parts = {g: GripperTrajectory(np.concatenate(self._hmat[g]), np.concatenate(self._opening[g]))
                 for g in GRIPPERS}
        return BimanualTrajectory(parts["l"], parts["r"])


def concatenate(trajs: Sequence[BimanualTrajectory]) -> BimanualTrajectory:
    """Trajectories played one after the other."""
    if not trajs:
        raise ValueError("nothing to concatenate")
    parts = {
        g: GripperTrajectory(np.concatenate([t.gripper(g).hmat_t44 for t in trajs]),
                             np.concatenate([t.gripper(g).opening_t for t in trajs]))
        for g in GRIPPERS
    }
    return BimanualTrajectory(parts["l"], parts["r"])
