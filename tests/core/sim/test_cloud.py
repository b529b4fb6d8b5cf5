"""Observed clouds from capsule poses (pure numpy)."""

import numpy as np

from core.sim.cloud import CloudParams, observe_rope, voxel_downsample
from core.sim.geometry import segment_distances
from core.sim.state import state_from_nodes


def _rope(nodes: np.ndarray):
    return state_from_nodes(nodes, n_links=70, link_length=0.02, radius=0.005)


def _crossing_rope():
    # a loop: along x, around, and back across itself 1 cm higher at the crossing (x = 0)
    s = np.linspace(0, 1, 400)
    x = np.interp(s, [0, 0.35, 0.5, 0.65, 1.0], [-0.6, 0.15, 0.25, 0.0, -0.05])
    y = np.interp(s, [0, 0.35, 0.5, 0.65, 1.0], [0.0, 0.0, 0.12, 0.12, -0.4])
    z = np.where(np.abs(x) < 0.05 * (s > 0.6) + 0.0, 0.015, 0.005)
    return _rope(np.stack([x, y, z], axis=1))


def _axis_distance(st, pts: np.ndarray) -> np.ndarray:
    a, b = st.capsule_ends()
    return np.array([segment_distances(a, b, np.repeat(p[None], len(a), 0), np.repeat(p[None], len(a), 0)).min()
                     for p in pts])


def test_visible_points_lie_on_the_upper_surface() -> None:
    from core.sim.cloud import DEFAULT_CLOUD, rope_surface_points, visible_points

    st = _crossing_rope()
    surf = rope_surface_points(st.position_l3, st.quaternion_l4, link_length=0.02, radius=0.005)
    seen = visible_points(surf, pixel=DEFAULT_CLOUD.pixel, table_top=0.0, clearance=0.0005)
    assert len(seen) > 500
    d = _axis_distance(st, seen)
    # on the capsule surface (a few just inside the neighbour capsule where the caps overlap at bends)
    assert np.all(d <= 0.005 + 1e-9) and np.all(d > 0.0035) and np.mean(np.abs(d - 0.005) < 1e-9) > 0.95
    assert np.all(seen[:, 2] > 0.0)


def test_cloud_has_at_most_150_points_near_the_rope_top() -> None:
    st = _crossing_rope()
    cloud = observe_rope(st.position_l3, st.quaternion_l4, link_length=0.02, radius=0.005)
    assert 30 <= len(cloud) <= 150
    assert np.all(_axis_distance(st, cloud) <= 0.015)  # a voxel centroid of surface points
    assert np.all(cloud[:, 2] > 0.005)  # centroids of the *upper* half are above the lower axis


def test_budget_grows_the_voxel_until_150_points() -> None:
    s = np.linspace(0, 1, 2000)
    spiral = np.stack([0.4 * s * np.cos(14 * s), 0.4 * s * np.sin(14 * s), np.full_like(s, 0.005)], axis=1)
    st = state_from_nodes(spiral, n_links=300, link_length=0.01, radius=0.004)
    dense = observe_rope(st.position_l3, st.quaternion_l4, link_length=0.01, radius=0.004,
                         params=CloudParams(max_points=10_000))
    capped = observe_rope(st.position_l3, st.quaternion_l4, link_length=0.01, radius=0.004)
    assert len(dense) > 150 >= len(capped) > 100


def test_occluded_lower_strand_is_not_seen() -> None:
    # one capsule 2 cm above another, crossing: the lower one's top is hidden where they overlap
    from core.sim.cloud import rope_surface_points, visible_points

    pos = np.array([[0.0, 0.0, 0.005], [0.0, 0.0, 0.025]])
    quat = np.array([[0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)], [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]])
    pts = visible_points(rope_surface_points(pos, quat, link_length=0.02, radius=0.005), pixel=0.003,
                         table_top=0.0, clearance=0.0005)
    under = (np.abs(pts[:, 0]) < 0.004) & (np.abs(pts[:, 1]) < 0.004)
    assert np.all(pts[under, 2] > 0.02)


def test_noise_is_seeded() -> None:
    st = _crossing_rope()
    args = dict(link_length=0.02, radius=0.005, noise_std=0.002)
    a = observe_rope(st.position_l3, st.quaternion_l4, seed=7, **args)
    b = observe_rope(st.position_l3, st.quaternion_l4, seed=7, **args)
    c = observe_rope(st.position_l3, st.quaternion_l4, seed=8, **args)
    clean = observe_rope(st.position_l3, st.quaternion_l4, link_length=0.02, radius=0.005)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 0.001 < np.std(a - clean) < 0.003


def test_voxel_downsample_centroids() -> None:
    pts = np.array([[0.001, 0.001, 0.001], [0.003, 0.001, 0.001], [0.030, 0.0, 0.0]])
    out = voxel_downsample(pts, 0.025)
    assert np.allclose(out, [[0.002, 0.001, 0.001], [0.030, 0.0, 0.0]])
