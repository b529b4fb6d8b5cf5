"""Observed point cloud of a rope as a downward camera sees it (pure numpy, no pybullet).

Index letters: l = capsule, k = surface sample, m = cloud point. The camera is orthographic, looking
along -z: of all the rope's surface, it sees per image pixel the highest point, provided it is above
the table top. The visible points are voxel-downsampled (centroid per voxel) at ``voxel`` metres; the
voxel grows by ``voxel_step`` until at most ``max_points`` remain. Optional Gaussian noise is drawn
from ``np.random.default_rng(seed)``, so a seed reproduces the cloud exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.sim.geometry import quat_to_matrix


@dataclass(frozen=True)
class CloudParams:
    voxel: float = 0.025
    voxel_step: float = 0.001
    max_points: int = 150
    pixel: float = 0.003  # camera pixel edge (m): one visible point per pixel
    axial_spacing: float = 0.002  # surface sampling density along a capsule (finer than pixel)
    n_around: int = 20  # samples around a capsule's circumference (only the upper ones are kept)
    table_clearance: float = 0.0005  # points closer than this above the table top are not seen

    def __post_init__(self) -> None:
        if not (self.voxel > 0 and self.voxel_step > 0 and self.max_points >= 1 and self.pixel > 0):
            raise ValueError("voxel, voxel_step, pixel must be positive and max_points >= 1")


DEFAULT_CLOUD = CloudParams()


def rope_surface_points(
    position_l3: np.ndarray,
    quaternion_l4: np.ndarray,
    *,
    link_length: float,
    radius: float,
    params: CloudParams = DEFAULT_CLOUD,
) -> np.ndarray:
    """Samples (K, 3) of the upward-facing half of each capsule's surface (cylinder part plus the two
    outer caps of the rope's ends), before occlusion."""
    pos = np.asarray(position_l3, float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"position_l3 must have shape (L, 3), got {pos.shape}")
    rot_l33 = quat_to_matrix(quaternion_l4)
    e1, e2, axis = rot_l33[:, :, 0], rot_l33[:, :, 1], rot_l33[:, :, 2]
    n_axial = max(2, int(np.ceil(link_length / params.axial_spacing)) + 1)
    s_a = np.linspace(-0.5 * link_length, 0.5 * link_length, n_axial)
    phi = np.linspace(0.0, 2 * np.pi, params.n_around, endpoint=False)
    ring_lp3 = np.cos(phi)[None, :, None] * e1[:, None, :] + np.sin(phi)[None, :, None] * e2[:, None, :]
    # cylinder: (L, axial, around, 3)
    pts = (
        pos[:, None, None, :]
        + s_a[None, :, None, None] * axis[:, None, None, :]
        + radius * ring_lp3[:, None, :, :]
    )
    normals = np.broadcast_to(ring_lp3[:, None, :, :], pts.shape)
    pts_k3 = pts.reshape(-1, 3)
    up_k = normals.reshape(-1, 3)[:, 2] > 0
    # outer hemispherical caps at both rope ends
    caps = []
    theta = np.linspace(0.0, 0.5 * np.pi, 5)[1:]  # polar angle from the end direction
    for idx, sign in ((0, -1.0), (pos.shape[0] - 1, 1.0)):
        centre = pos[idx] + sign * 0.5 * link_length * axis[idx]
        d = np.cos(theta)[:, None, None] * (sign * axis[idx])[None, None, :] + np.sin(theta)[:, None, None] * (
            np.cos(phi)[None, :, None] * e1[idx][None, None, :] + np.sin(phi)[None, :, None] * e2[idx][None, None, :]
        )
        d = d.reshape(-1, 3)
        caps.append((centre + radius * d)[d[:, 2] > 0])
    return np.concatenate([pts_k3[up_k], *caps], axis=0)


def visible_points(points_k3: np.ndarray, *, pixel: float, table_top: float, clearance: float) -> np.ndarray:
    """The highest point per ``pixel`` x ``pixel`` cell (an orthographic top-down depth image),
    dropping points not above ``table_top + clearance``. Returns (K', 3) sorted by cell."""
    pts = np.asarray(points_k3, float)
    pts = pts[pts[:, 2] > table_top + clearance]
    if len(pts) == 0:
        return pts.reshape(0, 3)
    cell = _cell_keys(np.floor(pts[:, :2] / pixel).astype(np.int64))
    # sort by cell, then by descending z: the first row of each cell is its highest point
    order = np.lexsort((-pts[:, 2], cell))
    cell_sorted = cell[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell_sorted[1:] != cell_sorted[:-1]
    return pts[order[first]]


def _cell_keys(idx_kd: np.ndarray) -> np.ndarray:
    """One int64 per row of integer cell indices (K, D), ordered like the rows lexicographically."""
    lo = idx_kd.min(axis=0)
    span = idx_kd.max(axis=0) - lo + 1
    key = np.zeros(len(idx_kd), dtype=np.int64)
    for d in range(idx_kd.shape[1]):
        key = key * span[d] + (idx_kd[:, d] - lo[d])
    return key


def voxel_downsample(points_k3: np.ndarray, voxel: float) -> np.ndarray:
    """Centroid of the points in each occupied ``voxel`` cube (grid anchored at the origin), in
    lexicographic voxel order. Returns (M, 3)."""
    pts = np.asarray(points_k3, float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_k3 must have shape (K, 3), got {pts.shape}")
    if not voxel > 0:
        raise ValueError(f"voxel must be positive, got {voxel}")
    if len(pts) == 0:
        return pts.reshape(0, 3)
    keys = _cell_keys(np.floor(pts / voxel).astype(np.int64))
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=pts[:, d], minlength=len(counts)) for d in range(3)], axis=1)
    return sums / counts[:, None]


def downsample_to_budget(points_k3: np.ndarray, params: CloudParams = DEFAULT_CLOUD) -> np.ndarray:
    """Voxel-downsample at ``params.voxel``, growing the voxel by ``voxel_step`` until at most
    ``max_points`` points remain."""
    voxel = params.voxel
    cloud = voxel_downsample(points_k3, voxel)
    while len(cloud) > params.max_points:
        voxel += params.voxel_step
        cloud = voxel_downsample(points_k3, voxel)
    return cloud


def observe_rope(
    position_l3: np.ndarray,
    quaternion_l4: np.ndarray,
    *,
    link_length: float,
    radius: float,
    table_top: float = 0.0,
    noise_std: float = 0.0,
    seed: int | None = None,
    params: CloudParams = DEFAULT_CLOUD,
) -> np.ndarray:
    """The observed cloud (M, 3), M <= ``params.max_points``, of a rope with the given capsule poses."""
    if noise_std < 0:
        raise ValueError(f"noise_std must be non-negative, got {noise_std}")
    surface = rope_surface_points(position_l3, quaternion_l4, link_length=link_length, radius=radius, params=params)
    seen = visible_points(surface, pixel=params.pixel, table_top=table_top, clearance=params.table_clearance)
    cloud = downsample_to_budget(seen, params)
    if noise_std > 0:
        rng = np.random.default_rng(seed)
        cloud = cloud + rng.normal(0.0, noise_std, size=cloud.shape)
    return cloud
