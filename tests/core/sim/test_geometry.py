"""Pure-numpy geometry of capsule ropes."""

import numpy as np
import pytest

from core.sim.geometry import (
    frames_along,
    matrix_to_quat,
    min_nonneighbour_distance,
    nodes_from_poses,
    quat_multiply,
    quat_to_matrix,
    resample_chords,
    rotation_angle,
    segment_distances,
    slerp,
)


def _random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_matrix_round_trip() -> None:
    rng = np.random.default_rng(0)
    q = _random_quats(rng, 50)
    r = quat_to_matrix(q)
    assert np.allclose(r @ r.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(r), 1.0)
    q2 = matrix_to_quat(r)
    # same rotation up to sign
    assert np.allclose(np.abs(np.sum(q * q2, axis=1)), 1.0, atol=1e-12)


def test_quat_multiply_matches_matrix_product() -> None:
    rng = np.random.default_rng(1)
    a, b = _random_quats(rng, 20), _random_quats(rng, 20)
    assert np.allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)


def test_slerp_endpoints_and_constant_speed() -> None:
    rng = np.random.default_rng(2)
    q0, q1 = _random_quats(rng, 2)
    u = np.linspace(0, 1, 11)
    qs = slerp(q0, q1, u)
    assert np.allclose(np.abs(qs[0] @ q0), 1.0) and np.allclose(np.abs(qs[-1] @ q1), 1.0)
    steps = [rotation_angle(qs[k], qs[k + 1]) for k in range(10)]
    assert np.allclose(steps, steps[0], atol=1e-9)


def test_segment_distances_against_dense_sampling() -> None:
    rng = np.random.default_rng(3)
    a0, a1, b0, b1 = (rng.normal(size=(40, 3)) for _ in range(4))
    b1[:5] = b0[:5] + (a1[:5] - a0[:5])  # parallel pairs
    d = segment_distances(a0, a1, b0, b1)
    t = np.linspace(0, 1, 401)
    for k in range(40):
        pa = a0[k] + t[:, None] * (a1[k] - a0[k])
        pb = b0[k] + t[:, None] * (b1[k] - b0[k])
        brute = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=2))
        assert d[k] <= brute + 1e-12
        assert d[k] >= brute - 1e-2 * np.linalg.norm(a1[k] - a0[k]) - 1e-2 * np.linalg.norm(b1[k] - b0[k])


def test_resample_chords_exact_length_along_a_curve() -> None:
    s = np.linspace(0, np.pi, 200)
    arc = np.stack([0.3 * np.cos(s), 0.3 * np.sin(s), np.zeros_like(s)], axis=1)
    pts = resample_chords(arc, 0.02, 40)
    assert pts.shape == (41, 3)
    assert np.allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.02, atol=1e-12)
    assert np.allclose(np.linalg.norm(pts[:, :2], axis=1), 0.3, atol=1e-3)  # stays on the arc


def test_resample_chords_extends_a_short_polyline_straight() -> None:
    line = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    pts = resample_chords(line, 0.02, 10)
    assert np.allclose(pts[:, 0], np.arange(11) * 0.02) and np.allclose(pts[:, 1:], 0.0)


def test_frames_along_point_along_segments_without_twist() -> None:
    s = np.linspace(0, 2.0, 30)
    helix = np.stack([0.2 * np.cos(s), 0.2 * np.sin(s), 0.05 * s], axis=1)
    pts = resample_chords(helix, 0.02, 25)
    q = frames_along(pts)
    rot = quat_to_matrix(q)
    d = np.diff(pts, axis=0)
    assert np.allclose(rot[:, :, 2], d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-12)
    # relative rotation of neighbours has no component about the capsule axis (pure bend)
    rel = np.einsum("kji,kjl->kil", rot[:-1], rot[1:])  # R_k^T R_{k+1}
    twist = np.arctan2(rel[:, 1, 0] - rel[:, 0, 1], rel[:, 0, 0] + rel[:, 1, 1])
    assert np.max(np.abs(twist)) < 1e-9
    assert np.allclose(nodes_from_poses(0.5 * (pts[:-1] + pts[1:]), q, 0.02), pts, atol=1e-12)


def test_min_nonneighbour_distance_finds_the_crossing_pair() -> None:
    pts = np.stack([np.linspace(-0.1, 0.1, 11), np.zeros(11), np.zeros(11)], axis=1)
    q = frames_along(pts)
    pos = 0.5 * (pts[:-1] + pts[1:])
    # a straight chain: capsules l and l + 2 are a link length apart, nothing closer than the cap
    d, pair = min_nonneighbour_distance(pos, q, 0.02, cap=0.015)
    assert pair == (-1, -1) and d == pytest.approx(0.015)
    # add a capsule along world y crossing the chain 7 mm above it
    pos2 = np.concatenate([pos, [[0.01, 0.0, 0.007]]])
    q2 = np.concatenate([q, [[np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]]])
    d2, pair2 = min_nonneighbour_distance(pos2, q2, 0.02, cap=0.015)
    assert d2 == pytest.approx(0.007) and pair2[1] == len(pos)
