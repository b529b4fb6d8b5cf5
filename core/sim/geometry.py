"""Pure-numpy geometry of capsule ropes (no pybullet): quaternions, capsule ends, polylines, distances.

Index letters: l = capsule (link), n = node (polyline point), k = generic batch, p = pair.
Quaternions are xyzw (pybullet's order). A capsule's axis is its local z axis; its cylinder part runs
from ``centre - h * axis`` to ``centre + h * axis`` with ``h = link_length / 2``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

_Z = np.array([0.0, 0.0, 1.0])


def _check(name: str, a: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != len(tail) + 1 or a.shape[1:] != tail:
        raise ValueError(f"{name} must have shape (K, {', '.join(map(str, tail))}), got {a.shape}")
    return a


def quat_to_matrix(quat_k4: np.ndarray) -> np.ndarray:
    """Rotation matrices (K, 3, 3) of xyzw quaternions (K, 4) (normalised here)."""
    q = _check("quat_k4", quat_k4, (4,))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(rot_k33: np.ndarray) -> np.ndarray:
    """xyzw quaternions (K, 4) of rotation matrices (K, 3, 3), with w >= 0."""
    r = _check("rot_k33", rot_k33, (3, 3))
    out = np.empty((r.shape[0], 4))
    for k, m in enumerate(r):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
        q_arr = np.asarray(q)
        q_arr /= np.linalg.norm(q_arr)
        out[k] = q_arr if q_arr[3] >= 0 else -q_arr
    return out


def slerp(q0_4: np.ndarray, q1_4: np.ndarray, u: float | np.ndarray) -> np.ndarray:
    """Spherical interpolation between two xyzw quaternions at fraction(s) ``u``; shape (4,) or (K, 4)."""
    q0 = np.asarray(q0_4, float) / np.linalg.norm(q0_4)
    q1 = np.asarray(q1_4, float) / np.linalg.norm(q1_4)
    u_k = np.atleast_1d(np.asarray(u, float))
    dot = float(q0 @ q1)
    if dot < 0:  # take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:
        out = q0[None] + u_k[:, None] * (q1 - q0)[None]
    else:
        theta = np.arccos(dot)
        s = np.sin(theta)
        out = (np.sin((1 - u_k) * theta) / s)[:, None] * q0[None] + (np.sin(u_k * theta) / s)[:, None] * q1[None]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out if np.ndim(u) else out[0]


def rotation_angle(q0_4: np.ndarray, q1_4: np.ndarray) -> float:
    """Angle (rad) of the rotation taking quaternion q0 to q1."""
    q0 = np.asarray(q0_4, float) / np.linalg.norm(q0_4)
    q1 = np.asarray(q1_4, float) / np.linalg.norm(q1_4)
    return float(2.0 * np.arccos(min(1.0, abs(float(q0 @ q1)))))


def quat_z_axis(quat_k4: np.ndarray) -> np.ndarray:
    """The rotated z axis (K, 3) of unit xyzw quaternions (K, 4): the capsule axis direction."""
    q = np.asarray(quat_k4, dtype=np.float64)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)], axis=1)


def capsule_ends(position_l3: np.ndarray, quaternion_l4: np.ndarray,
                 link_length: float) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points (L, 3) each of the capsules' axis segments (unit quaternions)."""
    pos = _check("position_l3", position_l3, (3,))
    half = 0.5 * link_length * quat_z_axis(quaternion_l4)
    return pos - half, pos + half


def nodes_from_poses(position_l3: np.ndarray, quaternion_l4: np.ndarray, link_length: float) -> np.ndarray:
    """Rope polyline (L + 1, 3): first start point, the L - 1 joints (midpoint of the two capsules'
    touching ends) and the last end point."""
    start_l3, end_l3 = capsule_ends(position_l3, quaternion_l4, link_length)
    joints = 0.5 * (end_l3[:-1] + start_l3[1:])
    return np.concatenate([start_l3[:1], joints, end_l3[-1:]], axis=0)


def joint_gaps(position_l3: np.ndarray, quaternion_l4: np.ndarray, link_length: float) -> np.ndarray:
    """Distance (L - 1,) between capsule l's end point and capsule l + 1's start point."""
    start_l3, end_l3 = capsule_ends(position_l3, quaternion_l4, link_length)
    return np.linalg.norm(end_l3[:-1] - start_l3[1:], axis=1)


def segment_distances(a0_k3: np.ndarray, a1_k3: np.ndarray, b0_k3: np.ndarray, b1_k3: np.ndarray) -> np.ndarray:
    """Minimum distance (K,) between segments [a0, a1] and [b0, b1], row by row (Ericson, Real-Time
    Collision Detection 5.1.9; degenerate segments are points)."""
    d1 = a1_k3 - a0_k3
    d2 = b1_k3 - b0_k3
    r = a0_k3 - b0_k3
    a = np.einsum("kd,kd->k", d1, d1)
    e = np.einsum("kd,kd->k", d2, d2)
    f = np.einsum("kd,kd->k", d2, r)
    c = np.einsum("kd,kd->k", d1, r)
    b = np.einsum("kd,kd->k", d1, d2)
    eps = 1e-18
    a_ok = a > eps
    e_ok = e > eps
    safe_a = np.where(a_ok, a, 1.0)
    safe_e = np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    general = a_ok & e_ok
    s = np.where(general & (denom > eps), np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = np.where(general, (b * s + f) / safe_e, 0.0)
    # general case: clamp t and recompute s
    lo = general & (t < 0.0)
    hi = general & (t > 1.0)
    s = np.where(lo, np.clip(-c / safe_a, 0.0, 1.0), s)
    s = np.where(hi, np.clip((b - c) / safe_a, 0.0, 1.0), s)
    t = np.clip(t, 0.0, 1.0)
    # second segment a point: project onto the first; first a point: project onto the second
    only_a = a_ok & ~e_ok
    s = np.where(only_a, np.clip(-c / safe_a, 0.0, 1.0), s)
    only_b = ~a_ok & e_ok
    s = np.where(only_b, 0.0, s)
    t = np.where(only_b, np.clip(f / safe_e, 0.0, 1.0), t)
    p = a0_k3 + s[:, None] * d1
    q = b0_k3 + t[:, None] * d2
    return np.linalg.norm(p - q, axis=1)


def min_nonneighbour_distance(
    position_l3: np.ndarray, quaternion_l4: np.ndarray, link_length: float, *, cap: float | None = None
) -> tuple[float, tuple[int, int]]:
    """Smallest axis-to-axis distance between non-neighbour capsules, and the pair attaining it.

    Two capsules of radius r overlap by ``2 r - distance`` when that is positive. Only pairs whose
    centres are closer than ``cap`` (default ``2 * link_length``) are measured exactly; if there are
    none the result is ``(cap, (-1, -1))``, meaning "no pair closer than cap". Pass ``cap >=
    link_length + 2 r`` so that every overlapping pair is measured.
    """
    start_l3, end_l3 = capsule_ends(position_l3, quaternion_l4, link_length)
    return min_segment_pair_distance(start_l3, end_l3, cap=2.0 * link_length if cap is None else cap,
                                     link_length=link_length)


def min_segment_pair_distance(start_l3: np.ndarray, end_l3: np.ndarray, *, cap: float,
                              link_length: float) -> tuple[float, tuple[int, int]]:
    """``min_nonneighbour_distance`` for precomputed capsule axis segments (L, 3) each."""
    n = len(start_l3)
    if n < 3:
        return cap, (-1, -1)
    centre_l3 = 0.5 * (start_l3 + end_l3)
    # candidate pairs: centres closer than cap + link_length (a k-d tree is ~3x faster than all pairs)
    pairs = cKDTree(centre_l3).query_pairs(cap + link_length, output_type="ndarray")
    if len(pairs) == 0:
        return cap, (-1, -1)
    pairs = pairs[np.abs(pairs[:, 1] - pairs[:, 0]) >= 2]
    if len(pairs) == 0:
        return cap, (-1, -1)
    i, j = pairs[:, 0], pairs[:, 1]
    d = segment_distances(start_l3[i], end_l3[i], start_l3[j], end_l3[j])
    k = int(np.argmin(d))
    if d[k] >= cap:
        return cap, (-1, -1)
    lo, hi = sorted((int(i[k]), int(j[k])))
    return float(d[k]), (lo, hi)


def resample_chords(nodes_n3: np.ndarray, chord: float, n_chords: int) -> np.ndarray:
    """Walk along a polyline placing ``n_chords + 1`` points exactly ``chord`` apart (straight-line).

    Starts at the first node; each next point is the first point further along the polyline at
    distance ``chord`` from the previous one. Past the end, the polyline is extended straight along
    its last segment. Returns (n_chords + 1, 3).
    """
    nodes = _check("nodes_n3", nodes_n3, (3,))
    keep = np.concatenate([[True], np.linalg.norm(np.diff(nodes, axis=0), axis=1) > 1e-12])
    nodes = nodes[keep]
    if len(nodes) < 2:
        raise ValueError("the polyline needs at least two distinct points")
    last_dir = nodes[-1] - nodes[-2]
    last_dir /= np.linalg.norm(last_dir)
    out = [nodes[0].copy()]
    seg = 0  # current segment index; the search restarts from the current point on that segment
    cur_start = nodes[0].copy()
    for _ in range(n_chords):
        prev = out[-1]
        found = None
        while seg < len(nodes) - 1:
            a, b = (cur_start, nodes[seg + 1])
            d = b - a
            # Solve |a + u d - prev| = chord for the largest u in [0, 1] (the far intersection).
            m = a - prev
            qa = float(d @ d)
            qb = 2.0 * float(d @ m)
            qc = float(m @ m) - chord * chord
            disc = qb * qb - 4 * qa * qc
            if qa > 0 and disc >= 0:
                u = (-qb + np.sqrt(disc)) / (2 * qa)
                if 0.0 <= u <= 1.0:
                    found = a + u * d
                    cur_start = found.copy()
                    break
            seg += 1
            if seg < len(nodes) - 1:
                cur_start = nodes[seg].copy()
        if found is None:  # beyond the end: continue straight
            m = nodes[-1] - prev
            # point on the ray nodes[-1] + u * last_dir at distance chord from prev, u >= 0
            qb = 2.0 * float(last_dir @ m)
            qc = float(m @ m) - chord * chord
            u = (-qb + np.sqrt(max(qb * qb - 4 * qc, 0.0))) / 2.0
            found = nodes[-1] + max(u, 0.0) * last_dir
            if np.linalg.norm(found - prev) < 0.5 * chord:  # degenerate: prev far beyond the end
                found = prev + chord * last_dir
            seg = len(nodes) - 1
        out.append(found)
    return np.asarray(out)


def frames_along(nodes_n3: np.ndarray) -> np.ndarray:
    """Twist-free capsule orientations (L, 4) xyzw for the segments of a polyline.

    Each capsule's z axis points along its segment; x axes are parallel-transported from segment to
    segment (minimal rotation), starting from the one closest to world z x segment, so that the
    relative rotation of neighbours is a pure bend, with no twist.
    """
    nodes = _check("nodes_n3", nodes_n3, (3,))
    d = np.diff(nodes, axis=0)
    z_l3 = d / np.linalg.norm(d, axis=1, keepdims=True)
    rot = np.empty((len(z_l3), 3, 3))
    # first frame: x perpendicular to z, as close to horizontal-left as possible
    ref = np.cross(_Z, z_l3[0])
    if np.linalg.norm(ref) < 1e-9:
        ref = np.array([1.0, 0.0, 0.0])
    y = ref / np.linalg.norm(ref)
    x = np.cross(y, z_l3[0])
    for k, z in enumerate(z_l3):
        if k > 0:
            x = _transport(x, z_l3[k - 1], z)
        x = x - (x @ z) * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        rot[k] = np.stack([x, y, z], axis=1)
    return matrix_to_quat(rot)


def _transport(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotate v by the minimal rotation taking unit vector a to unit vector b."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(a @ b)
    if s < 1e-12:
        return v if c > 0 else -v
    k = axis / s
    return v * c + np.cross(k, v) * s + k * (k @ v) * (1 - c)


def quat_multiply(a_k4: np.ndarray, b_k4: np.ndarray) -> np.ndarray:
    """Hamilton products a * b of xyzw quaternions, broadcasting over leading axes (..., 4)."""
    a = np.asarray(a_k4, float)
    b = np.asarray(b_k4, float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )
