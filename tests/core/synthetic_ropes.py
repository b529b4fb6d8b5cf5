"""Synthetic rope clouds and known warps for registration tests (not a test module).

A rope is a smooth random planar curve of 1.4 m on the table (z = 6 mm), sampled every 2.5 cm
(57 points), like the simulator's voxel-downsampled observation.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from core.registration.tps import TPS

Warp = Callable[[np.ndarray], np.ndarray]


def rope_cloud(seed: int, *, length: float = 1.4, spacing: float = 0.025, height: float = 0.006) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, 2000)
    angle = np.zeros_like(t)
    for k in (1, 2, 3):
        angle += rng.normal(0.0, 1.2 / k) * np.sin(np.pi * k * t + rng.uniform(0.0, 2 * np.pi))
    xy = np.cumsum(np.c_[np.cos(angle), np.sin(angle)], axis=0)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    xy *= length / arc[-1]
    arc *= length / arc[-1]
    xy -= xy.mean(axis=0)
    s = np.arange(0.0, length + 1e-9, spacing)
    pts = np.c_[np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])]
    return np.c_[pts, np.full(len(pts), height)]


def rigid_warp(angle: float, shift_xy: tuple[float, float]) -> Warp:
    """Rotation about the vertical axis through the origin, then a horizontal shift."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shift = np.array([shift_xy[0], shift_xy[1], 0.0])
    return lambda p: p @ rot.T + shift


def bend_warp(amplitude: float) -> Warp:
    """A smooth in-plane bend; amplitude in metres."""

    def warp(p: np.ndarray) -> np.ndarray:
        q = p.copy()
        q[:, 1] += amplitude * np.sin(2.0 * p[:, 0])
        q[:, 0] += 0.5 * amplitude * np.cos(1.5 * p[:, 1])
        return q

    return warp


def tps_warp(seed: int, amplitude: float) -> Warp:
    """A random TPS with 6 in-plane control displacements of about ``amplitude`` metres."""
    rng = np.random.default_rng(seed)
    centres = np.c_[rng.uniform(-0.6, 0.6, (6, 2)), np.zeros(6)]
    w = np.c_[rng.normal(0.0, 1.0, (6, 2)), np.zeros(6)]
    w -= w.mean(axis=0)  # sum w = 0 keeps the warp bounded far away
    w *= amplitude / np.abs(w).max()
    spline = TPS(centres, w, np.eye(3), np.zeros(3))
    return spline.transform_points


def perturbed_scene(
    truth_n3: np.ndarray, seed: int, *, noise: float = 0.0, missing: float = 0.0, outliers: float = 0.0
) -> np.ndarray:
    """The warped rope with Gaussian noise, a random fraction of points dropped and uniform outliers
    (in the rope's bounding box grown by 5 cm, up to 2 cm above the table), shuffled."""
    rng = np.random.default_rng(seed)
    n = len(truth_n3)
    keep = rng.random(n) >= missing
    pts = truth_n3[keep] + rng.normal(0.0, noise, (int(keep.sum()), 3))
    k = int(round(outliers * n))
    lo, hi = truth_n3.min(axis=0) - 0.05, truth_n3.max(axis=0) + 0.05
    extra = rng.uniform(lo, hi, (k, 3))
    extra[:, 2] = rng.uniform(0.0, 0.02, k)
    cloud = np.r_[pts, extra]
    return cloud[rng.permutation(len(cloud))]


def distance_to_curve(points_m3: np.ndarray, curve_n3: np.ndarray) -> np.ndarray:
    """Distance from each point to the polyline through ``curve_n3``."""
    s = np.linspace(0.0, 1.0, 25)[:, None]
    dense = np.concatenate([curve_n3[i] * (1 - s) + curve_n3[i + 1] * s for i in range(len(curve_n3) - 1)])
    return cKDTree(dense).query(points_m3)[0]
