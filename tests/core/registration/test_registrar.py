"""Bidirectional TPS-RPM: reference agreement, known warps, batch = single, cost ranking, errors."""

import dataclasses

import numpy as np
import pytest

from core.registration.registrar import (
    CHEAP,
    COMPONENT_NAMES,
    EXACT,
    BatchRegistrar,
    RegistrationParams,
    UnitBox,
    register,
    unscale_tps,
)
from core.registration.tps import TPSSolver
from tests.core.synthetic_ropes import (
    bend_warp,
    distance_to_curve,
    perturbed_scene,
    rigid_warp,
    rope_cloud,
    tps_warp,
)


def _reference(x_world, y_world, params):
    """The algorithm of core.registration.registrar's docstring in plain float64 numpy (no kernel code)."""
    bx, by = UnitBox.fit(x_world), UnitBox.fit(y_world)
    x, y = bx.apply(x_world), by.apply(y_world)
    sf = TPSSolver.from_points(x, rot_coef=params.rot_coef)
    sg = TPSSolver.from_points(y, rot_coef=params.rot_coef)
    n, m = len(x), len(y)
    prior, frac = params.outlier_prior, params.outlier_frac
    vf, vg = np.zeros((sf.n_reduced, 3)), np.zeros((sg.n_reduced, 3))
    for i, (bend, rad) in enumerate(zip(params.bend_schedule, params.radius_schedule, strict=True)):
        xw, yw = (x, y) if i == 0 else (sf.e_pn.T @ vf, sg.e_pn.T @ vg)
        dist = np.linalg.norm(xw[:, None] - y[None], axis=2) + np.linalg.norm(x[:, None] - yw[None], axis=2)
        arg = -dist / (2 * rad)
        prob = np.where(arg < -50, 0.0, np.exp(arg))
        full = np.full((n + 1, m + 1), prior)
        full[:n, :m] = prob
        full[n, m] = prior * np.sqrt(n * m)
        row_mass, col_mass = np.r_[np.ones(n), m * frac], np.r_[np.ones(m), n * frac]
        r = np.ones(n + 1)
        for _ in range(params.sinkhorn_iters):
            c = col_mass / (r @ full)
            r = row_mass / (full @ c)
        row_p = r[:n, None] * prob * c[None, :m]
        col_p = r[:n, None] * prob * (col_mass / (r @ full))[None, :m]
        xt = row_p @ y + (1 - row_p.sum(1))[:, None] * xw
        yt = col_p.T @ x + (1 - col_p.sum(0))[:, None] * yw
        vf, vg = sf.reduced_solution(xt, bend), sg.reduced_solution(yt, bend)
    fx, gy = sf.e_pn.T @ vf, sg.e_pn.T @ vg
    comps = [((fx - xt) ** 2).sum(), ((gy - yt) ** 2).sum(), (sf.lam_p[:, None] * vf**2).sum(),
             (sg.lam_p[:, None] * vg**2).sum()]
    return np.array(comps), unscale_tps(sf.tps_from_reduced(vf), bx, by, x_world), row_p


@pytest.mark.parametrize("params", [CHEAP, EXACT], ids=["cheap", "exact"])
def test_kernel_matches_float64_reference(params):
    x = rope_cloud(0)
    y = perturbed_scene(bend_warp(0.05)(x), 1, noise=0.002, missing=0.1, outliers=0.05)
    reg = register(x, y, params=params)
    comps, f_ref, corr_ref = _reference(x, y, params)
    np.testing.assert_allclose(reg.components.as_array(), comps, rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(reg.transform_points(x), f_ref.transform_points(x), atol=2e-5)
    np.testing.assert_allclose(reg.corr_nm, corr_ref, atol=1e-4)


@pytest.mark.parametrize(("params", "tol"), [(CHEAP, 0.004), (EXACT, 0.001)], ids=["cheap", "exact"])
def test_self_registration_is_identity_with_zero_cost(params, tol):
    x = rope_cloud(1)
    reg = register(x, x, params=params)
    assert reg.cost < 5 * tol
    assert np.abs(reg.transform_points(x) - x).max() < tol
    assert np.abs(reg.g.transform_points(x) - x).max() < tol
    np.testing.assert_allclose(reg.cost, sum(getattr(reg.components, k) for k in COMPONENT_NAMES))


@pytest.mark.parametrize(
    "warp",
    [rigid_warp(0.15, (0.1, -0.05)), rigid_warp(-0.1, (-0.08, 0.12)), bend_warp(0.08), tps_warp(3, 0.08)],
    ids=["rigid1", "rigid2", "bend", "tps"],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_warps_of_noisy_ropes(warp, seed):
    x = rope_cloud(seed)
    truth = warp(x)
    y = perturbed_scene(truth, 10 + seed, noise=0.001)
    reg = register(x, y, params=EXACT)
    fx = reg.transform_points(x)
    err = np.linalg.norm(fx - truth, axis=1)
    assert err.mean() < 0.003 and err.max() < 0.008, (err.mean(), err.max())
    assert np.median(np.linalg.norm(reg.g.transform_points(fx) - x, axis=1)) < 0.002


@pytest.mark.parametrize("warp", [rigid_warp(0.15, (0.1, -0.05)), bend_warp(0.08), tps_warp(3, 0.08)],
                         ids=["rigid", "bend", "tps"])
@pytest.mark.parametrize("params", [CHEAP, EXACT], ids=["cheap", "exact"])
def test_missing_points_and_outliers_keep_the_warped_rope_on_the_scene_rope(warp, params):
    """Noise, 20% of the scene missing, 10% outliers. The warped demo rope lies on the true scene rope
    within millimetres; along the rope it may slide (a known TPS-RPM behaviour with unequal sampling),
    so the pointwise error is only bounded loosely."""
    for seed in range(3):
        x = rope_cloud(seed)
        truth = warp(x)
        y = perturbed_scene(truth, 20 + seed, noise=0.001, missing=0.2, outliers=0.1)
        reg = register(x, y, params=params)
        fx = reg.transform_points(x)
        on_rope = distance_to_curve(fx, truth)
        assert np.median(on_rope) < 0.003 and on_rope.mean() < 0.03, (np.median(on_rope), on_rope.mean())
        assert np.median(np.linalg.norm(fx - truth, axis=1)) < 0.08
        assert np.median(np.linalg.norm(reg.g.transform_points(fx) - x, axis=1)) < 0.006


def test_batch_and_single_registration_agree_exactly_for_mixed_cloud_sizes():
    rng = np.random.default_rng(3)
    demos = [rope_cloud(s, spacing=sp) for s, sp in [(0, 0.025), (1, 0.02), (2, 0.03), (3, 0.0095)]]
    demos.append(demos[0][rng.permutation(len(demos[0]))[:40]])
    scene = perturbed_scene(bend_warp(0.04)(rope_cloud(0)), 5, noise=0.002, outliers=0.05)
    batch = BatchRegistrar(demos, params=CHEAP)
    costs, comps = batch.costs(scene, return_components=True)
    assert costs.shape == (5,) and comps.shape == (5, 4)
    np.testing.assert_allclose(comps.sum(axis=1), costs)
    regs = batch.register_all(scene)
    for k, demo in enumerate(demos):
        single = register(demo, scene, params=CHEAP)
        np.testing.assert_allclose(single.cost, costs[k], rtol=1e-12)
        np.testing.assert_allclose(single.components.as_array(), comps[k], rtol=1e-12)
        np.testing.assert_allclose(regs[k].transform_points(demo), single.transform_points(demo), atol=1e-12)
        np.testing.assert_allclose(regs[k].corr_nm, single.corr_nm, atol=1e-12)
        assert single.corr_nm.shape == (len(demo), len(scene))
        assert np.all(single.corr_nm.sum(axis=1) <= 1 + 1e-5)
    np.testing.assert_array_equal(batch.costs(scene), costs)  # deterministic
    serial = BatchRegistrar(demos, params=CHEAP, parallel=False).costs(scene, return_components=True)
    np.testing.assert_allclose(serial[1], comps, rtol=1e-12)
    assert list(batch.n_points) == [len(d) for d in demos]


@pytest.mark.parametrize("warp_seed", [3, 7])
def test_costs_rank_light_warps_below_heavy_warps(warp_seed):
    """Demos that are more and more warped copies of the scene rope cost more and more."""
    x = rope_cloud(4)
    demos = [tps_warp(warp_seed, a)(x) for a in (0.0, 0.05, 0.1, 0.2)]
    scene = perturbed_scene(x, 6, noise=0.001)
    costs, comps = BatchRegistrar(demos, params=CHEAP).costs(scene, return_components=True)
    assert np.all(np.diff(costs) > 0), costs
    assert np.all(np.diff(comps[:, 2]) > 0)  # bending of f grows with the warp
    assert register(tps_warp(warp_seed, 0.02)(x), x).cost < register(tps_warp(warp_seed, 0.15)(x), x).cost


def test_coplanar_and_collinear_clouds_register():
    line = np.c_[np.linspace(-0.6, 0.6, 40), np.zeros(40), np.full(40, 0.006)]
    reg = register(line, line + [0.05, 0.02, 0.0], params=EXACT)
    assert np.abs(reg.transform_points(line) - (line + [0.05, 0.02, 0.0])).max() < 0.005


def test_params_match_the_design_and_validate():
    assert (CHEAP.n_iter, CHEAP.bend_init, CHEAP.bend_final, CHEAP.rad_init, CHEAP.rad_final) == (
        10, 0.1, 0.001, 0.1, 0.005)
    assert (EXACT.n_iter, EXACT.bend_init, EXACT.bend_final, EXACT.rad_final) == (50, 10.0, 0.001, 0.005)
    assert CHEAP.rot_coef == (1e-4, 1e-4, 1e-1)
    assert (CHEAP.outlier_prior, CHEAP.outlier_frac, CHEAP.sinkhorn_iters) == (0.1, 0.01, 10)
    np.testing.assert_allclose(CHEAP.bend_schedule[[0, -1]], [0.1, 0.001])
    assert np.allclose(np.diff(np.log(EXACT.radius_schedule)), np.log(0.05) / 49)
    for bad in [{"n_iter": 0}, {"rad_final": 0.0}, {"outlier_frac": -1.0}, {"rot_coef": (1.0, 1.0)}]:
        with pytest.raises(ValueError):
            dataclasses.replace(CHEAP, **bad)
    assert isinstance(EXACT, RegistrationParams)


@pytest.mark.parametrize(
    ("cloud", "match"),
    [
        (np.zeros((0, 3)), "at least 4"),
        (np.zeros((3, 3)), "at least 4"),
        (np.zeros((10, 2)), "shape"),
        (np.full((10, 3), np.nan), "NaN"),
        (np.zeros((10, 3)), "zero extent"),
        (np.r_[rope_cloud(0)[:10], rope_cloud(0)[:1]], "duplicate"),
    ],
)
def test_bad_clouds_are_rejected(cloud, match):
    good = rope_cloud(0)
    with pytest.raises(ValueError, match=match):
        register(cloud, good)
    with pytest.raises(ValueError, match=match):
        register(good, cloud)
    with pytest.raises(ValueError, match=match):
        BatchRegistrar([good, cloud])


def test_kernel_exp_is_accurate_and_cuts_to_zero():
    from numba import njit

    from core.registration.tps_rpm_kernel import _exp_nonpos

    @njit(fastmath=True)
    def vec_exp(a, out):
        for i in range(a.size):
            out[i] = _exp_nonpos(a[i])

    a = -np.linspace(0.0, 60.0, 20001).astype(np.float32)
    out = np.empty_like(a)
    vec_exp(a, out)
    ref = np.exp(a.astype(np.float64))
    live = a >= -50
    assert np.max(np.abs(out[live] - ref[live]) / ref[live]) < 1e-5
    assert np.all(out[~live] == 0.0)


def test_empty_library_is_rejected():
    with pytest.raises(ValueError, match="at least one"):
        BatchRegistrar([])
