"""The rope's state: capsule poses and velocities (pure numpy, no pybullet).

Index letters: l = capsule (link), n = node (l + 1 of them). Quaternions are xyzw; velocities are in
the world frame. The state is what ``RopeWorld.state()`` returns and ``RopeWorld.reset()`` restores
exactly; grippers and their attachments are not part of it (a world at rest between executions has
no grasps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.sim.geometry import capsule_ends, frames_along, joint_gaps, nodes_from_poses, resample_chords

CHORD_TOLERANCE = 0.05  # relative: a simulated rope's joints stretch well under 1%
STATE_COLUMNS = 13  # position (3), quaternion xyzw (4), linear velocity (3), angular velocity (3)


@dataclass(frozen=True, eq=False)
class RopeState:
    """Capsule centres ``position_l3``, orientations ``quaternion_l4`` (xyzw), velocities
    ``linear_velocity_l3`` and ``angular_velocity_l3``, and the ``link_length`` needed to turn poses
    into the rope polyline. Arrays are float64 and read-only."""

    position_l3: np.ndarray
    quaternion_l4: np.ndarray
    linear_velocity_l3: np.ndarray
    angular_velocity_l3: np.ndarray
    link_length: float

    def __post_init__(self) -> None:
        pos = np.array(self.position_l3, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
            raise ValueError(f"position_l3 must have shape (L, 3), got {pos.shape}")
        n = pos.shape[0]
        arrays = {"position_l3": pos}
        for name, width in (("quaternion_l4", 4), ("linear_velocity_l3", 3), ("angular_velocity_l3", 3)):
            a = np.array(getattr(self, name), dtype=np.float64)
            if a.shape != (n, width):
                raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
            arrays[name] = a
        for name, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} contains NaN or inf")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if not self.link_length > 0:
            raise ValueError(f"link_length must be positive, got {self.link_length}")
        object.__setattr__(self, "link_length", float(self.link_length))

    @property
    def n_links(self) -> int:
        return int(self.position_l3.shape[0])

    def to_array(self) -> np.ndarray:
        """(L, 13) float64: position, quaternion xyzw, linear velocity, angular velocity."""
        return np.concatenate(
            [self.position_l3, self.quaternion_l4, self.linear_velocity_l3, self.angular_velocity_l3], axis=1
        )

    @classmethod
    def from_array(cls, array_l13: np.ndarray, *, link_length: float) -> RopeState:
        a = np.asarray(array_l13, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != STATE_COLUMNS:
            raise ValueError(f"array_l13 must have shape (L, {STATE_COLUMNS}), got {a.shape}")
        return cls(a[:, 0:3], a[:, 3:7], a[:, 7:10], a[:, 10:13], link_length)

    @classmethod
    def at_rest(cls, position_l3: np.ndarray, quaternion_l4: np.ndarray, *, link_length: float) -> RopeState:
        """A state with the given poses and zero velocities."""
        pos = np.asarray(position_l3, dtype=np.float64)
        return cls(pos, quaternion_l4, np.zeros_like(pos), np.zeros_like(pos), link_length)

    def nodes(self) -> np.ndarray:
        """Rope polyline (L + 1, 3): first end point, shared joints, last end point."""
        return nodes_from_poses(self.position_l3, self.quaternion_l4, self.link_length)

    def capsule_ends(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis segment start and end points, (L, 3) each."""
        return capsule_ends(self.position_l3, self.quaternion_l4, self.link_length)

    def max_joint_gap(self) -> float:
        gaps = joint_gaps(self.position_l3, self.quaternion_l4, self.link_length)
        return float(gaps.max()) if len(gaps) else 0.0

    def equals(self, other: RopeState) -> bool:
        """Bit-exact equality of all arrays and the link length."""
        return self.link_length == other.link_length and bool(np.array_equal(self.to_array(), other.to_array()))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RopeState) and self.equals(other)

    __hash__ = None  # type: ignore[assignment]


def state_from_nodes(nodes_n3: np.ndarray, *, n_links: int, link_length: float, radius: float,
                     table_top: float = 0.0) -> RopeState:
    """A rope at rest along a polyline.

    The polyline (N, 3), N >= 2, is lifted where needed so that no node is below
    ``table_top + radius`` and given twist-free capsule frames, one capsule centred on each chord.
    A polyline that already is a rope of ``n_links`` links (its chords within ``CHORD_TOLERANCE`` of
    ``link_length``, e.g. a simulated state's nodes) is kept as it is: resampling it would walk the
    small stretch of every joint into a drift along the rope (up to 57 mm over a shipped state).
    Any other polyline is resampled from its first node into ``n_links`` chords of exactly
    ``link_length`` (extended straight past its end if it is too short; a longer one is cut).
    """
    nodes = np.asarray(nodes_n3, dtype=np.float64)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or nodes.shape[0] < 2:
        raise ValueError(f"nodes_n3 must have shape (N >= 2, 3), got {nodes.shape}")
    lifted = nodes.copy()
    lifted[:, 2] = np.maximum(lifted[:, 2], table_top + radius)
    chords = lifted if _is_rope(lifted, n_links, link_length) else resample_chords(lifted, link_length, n_links)
    # lifting after resampling could change chord lengths; resampling a lifted polyline keeps z >= bound
    # because chords interpolate between lifted points (convex combination), so no second pass needed.
    quat_l4 = frames_along(chords)
    centre_l3 = 0.5 * (chords[:-1] + chords[1:])
    return RopeState.at_rest(centre_l3, quat_l4, link_length=link_length)


def _is_rope(nodes_n3: np.ndarray, n_links: int, link_length: float) -> bool:
    if len(nodes_n3) != n_links + 1:
        return False
    chord_l = np.linalg.norm(np.diff(nodes_n3, axis=0), axis=1)
    return bool(np.all(np.abs(chord_l - link_length) <= CHORD_TOLERANCE * link_length))


def straight_nodes(*, n_links: int, link_length: float, radius: float, table_top: float = 0.0,
                   centre_xy: tuple[float, float] = (0.0, 0.0), angle: float = 0.0) -> np.ndarray:
    """Nodes (L + 1, 3) of a straight rope lying on the table, centred at ``centre_xy``, along the
    direction at ``angle`` (rad) from world x."""
    s = (np.arange(n_links + 1) - 0.5 * n_links) * link_length
    d = np.array([np.cos(angle), np.sin(angle), 0.0])
    out = np.array([centre_xy[0], centre_xy[1], table_top + radius])[None] + s[:, None] * d[None]
    return out
