"""Thin-plate splines: fit against an independent KKT solve, spectral solver, Jacobian, pose warping."""

import numpy as np
import pytest

from core.registration.tps import ROT_COEF, TPS, TPSSolver, fit_tps, orthonormalize_rotations, tps_kernel


def _points(seed, n=30, planar=False):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.5, 0.5, (n, 3))
    if planar:
        x[:, 2] = 0.006
    return x


def _kkt_fit(x, y, bend, rot, wt):
    """Reference: minimise sum wt |Q theta - y|^2 + bend tr(w'Kw) + sum rot_a |B_a - e_a|^2 subject to
    [1 X]' w = 0 with Lagrange multipliers (a different formulation from core.registration.tps)."""
    n = len(x)
    k = tps_kernel(x)
    q = np.c_[np.ones(n), x, k]
    h = q.T @ (wt[:, None] * q)
    h[4:, 4:] += bend * k
    h[1:4, 1:4] += np.diag(rot)
    rhs = q.T @ (wt[:, None] * y)
    rhs[1:4] += np.diag(rot)
    c = np.zeros((4, n + 4))
    c[:, 4:] = np.c_[np.ones(n), x].T
    kkt = np.block([[h, c.T], [c, np.zeros((4, 4))]])
    sol = np.linalg.lstsq(kkt, np.r_[rhs, np.zeros((4, 3))], rcond=None)[0]
    return sol[: n + 4]


@pytest.mark.parametrize("planar", [False, True])
def test_weighted_fit_matches_kkt_reference(planar):
    x = _points(0, planar=planar)
    rng = np.random.default_rng(1)
    y = x + rng.normal(0, 0.05, x.shape)
    wt = rng.uniform(0.1, 2.0, len(x))
    f = fit_tps(x, y, bend_coef=0.01, rot_coef=ROT_COEF, wt_n=wt)
    ref = _kkt_fit(x, y, 0.01, np.array(ROT_COEF), wt)
    np.testing.assert_allclose(f.theta_q3, ref, atol=1e-8)
    np.testing.assert_allclose(np.c_[np.ones(len(x)), x].T @ f.w_ng, 0.0, atol=1e-10)


def test_interpolates_without_regularisation_and_keeps_affine_maps_exact():
    x = _points(2)
    y = np.random.default_rng(3).normal(size=x.shape)
    f = fit_tps(x, y, bend_coef=0.0, rot_coef=0.0)
    np.testing.assert_allclose(f.transform_points(x), y, atol=1e-8)
    lin = np.array([[1.1, 0.2, 0.0], [-0.1, 0.9, 0.05], [0.0, 0.1, 1.0]])
    g = fit_tps(x, x @ lin + [0.1, -0.2, 0.3], bend_coef=0.1, rot_coef=0.0)
    np.testing.assert_allclose(g.lin_ag, lin, atol=1e-9)
    np.testing.assert_allclose(g.w_ng, 0.0, atol=1e-9)
    assert abs(g.bending_cost()) < 1e-12


def test_identity_targets_give_identity():
    x = _points(4, planar=True)
    f = fit_tps(x, x, bend_coef=0.1)
    q = _points(5, n=10)
    np.testing.assert_allclose(f.transform_points(q), q, atol=1e-9)


@pytest.mark.parametrize("shape", ["volume", "planar", "collinear"])
def test_spectral_solver_matches_dense_fit(shape):
    x = _points(6, planar=shape != "volume")
    if shape == "collinear":
        x = np.c_[np.linspace(-0.5, 0.5, 30), 0.3 * np.linspace(-0.5, 0.5, 30) + 0.1, np.zeros(30)]
    y = x + np.random.default_rng(7).normal(0, 0.03, x.shape)
    solver = TPSSolver.from_points(x)
    for bend in (10.0, 0.1, 0.001):
        f = fit_tps(x, y, bend_coef=bend)
        g = solver.fit(y, bend_coef=bend)
        np.testing.assert_allclose(g.theta_q3, f.theta_q3, atol=1e-7 * max(1.0, np.abs(f.theta_q3).max()))
        v = solver.reduced_solution(y, bend)
        np.testing.assert_allclose(solver.e_pn.T @ v, g.transform_points(x), atol=1e-9)
        assert np.isclose((solver.lam_p[:, None] * v**2).sum(), g.bending_cost(), rtol=1e-7, atol=1e-12)
        assert g.bending_cost() >= 0


def test_spectral_solver_rejects_coplanar_points_without_rotation_regulariser():
    with pytest.raises(ValueError, match="singular"):
        TPSSolver.from_points(_points(16, planar=True), rot_coef=0.0)
    TPSSolver.from_points(_points(16), rot_coef=0.0)  # a volume is fine


def test_rotation_regulariser_penalises_tilt_more_than_in_plane_turn():
    x = _points(8, planar=True)
    x[:, 2] = np.random.default_rng(9).uniform(0, 0.05, len(x))
    c, s = np.cos(0.3), np.sin(0.3)
    turn_z = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # about the vertical axis
    tilt_x = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # out of the table plane
    f_turn = fit_tps(x, x @ turn_z.T, bend_coef=0.1)
    f_tilt = fit_tps(x, x @ tilt_x.T, bend_coef=0.1)
    err_turn = np.abs(f_turn.transform_points(x) - x @ turn_z.T).max()
    err_tilt = np.abs(f_tilt.transform_points(x) - x @ tilt_x.T).max()
    assert err_turn < 1e-3 < err_tilt


def test_jacobian_matches_finite_differences():
    x = _points(10)
    f = fit_tps(x, x + np.random.default_rng(11).normal(0, 0.05, x.shape), bend_coef=0.01)
    q = _points(12, n=7) * 0.9
    jac = f.jacobian(q)
    assert jac.shape == (7, 3, 3)
    eps = 1e-6
    for a in range(3):
        dq = np.zeros(3)
        dq[a] = eps
        fd = (f.transform_points(q + dq) - f.transform_points(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, a], fd, atol=1e-6)


def test_transform_hmats_gives_proper_rotations_and_keeps_the_approach_axis():
    x = _points(13)
    f = fit_tps(x, x + np.random.default_rng(14).normal(0, 0.08, x.shape), bend_coef=0.01)
    rng = np.random.default_rng(15)
    hmat = np.repeat(np.eye(4)[None], 20, axis=0)
    for t in range(20):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        hmat[t, :3, :3] = q * np.sign(np.linalg.det(q))
        hmat[t, :3, 3] = rng.uniform(-0.4, 0.4, 3)
    out = f.transform_hmats(hmat)
    rot = out[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(out[:, 3], np.broadcast_to([0, 0, 0, 1], (20, 4)))
    np.testing.assert_allclose(out[:, :3, 3], f.transform_points(hmat[:, :3, 3]))
    z_warped = np.einsum("tga,ta->tg", f.jacobian(hmat[:, :3, 3]), hmat[:, :3, 2])
    np.testing.assert_allclose(rot[:, :, 2], z_warped / np.linalg.norm(z_warped, axis=1)[:, None], atol=1e-12)
    np.testing.assert_allclose(TPS.identity().transform_hmats(hmat), hmat, atol=1e-12)


def test_orthonormalize_rotations_degenerate_frame_falls_back_to_a_rotation():
    m = np.array([[[1.0, 0.0, 1.0], [0.0, 2.0, 0.0], [0.0, 0.0, 0.0]]])  # x parallel to z
    r = orthonormalize_rotations(m)
    np.testing.assert_allclose(r[0] @ r[0].T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(r[0]), 1.0)


@pytest.mark.parametrize(
    ("x", "y", "kwargs", "match"),
    [
        (np.zeros((5, 2)), np.zeros((5, 2)), {}, "shape"),
        (np.full((5, 3), np.nan), np.zeros((5, 3)), {}, "NaN"),
        (np.r_[_points(1, 5), _points(1, 1)], np.zeros((6, 3)), {}, "duplicate"),
        (_points(1, 5), np.zeros((4, 3)), {}, "shape"),
        (_points(1, 5), np.zeros((5, 3)), {"wt_n": -np.ones(5)}, "wt_n"),
        (_points(1, 5), np.zeros((5, 3)), {"bend_coef": -1.0}, "bend_coef"),
        (_points(1, 8, planar=True), np.zeros((8, 3)), {"rot_coef": 0.0}, "singular"),
    ],
)
def test_fit_rejects_bad_input(x, y, kwargs, match):
    kwargs = {"bend_coef": 0.1, **kwargs}
    with pytest.raises(ValueError, match=match):
        fit_tps(x, y, **kwargs)
