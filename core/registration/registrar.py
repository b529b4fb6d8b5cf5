"""Bidirectional TPS-RPM registration of point clouds, one pair or a whole library at once.

Index letters: k = demonstration (library entry), n = demo point, m = scene point, i = iteration.

Algorithm (paper §III-B; docs/design.md §6; the batch formulation of tpsopt, Lee / Hadfield-Menell):

1. Each cloud is scaled into a unit box on its own: ``u = s x + t`` with ``s = 1 / (largest extent)``
   and ``t`` moving the bounding-box centre to 0. Everything below happens in these coordinates; the
   returned warps are converted back to metres.
2. ``f`` (demo -> scene) and ``g`` (scene -> demo) start as the identity. For i = 0 .. n_iter-1 with
   bending ``b_i`` and radius ``r_i`` annealed log-linearly:

   - correspondence ``P_nm = exp(-(|f(x_n) - y_m| + |x_n - g(y_m)|) / (2 r_i))`` with Euclidean (not
     squared) distances, as in rapprentice's ``tps_rpm_bij`` and tpsopt's batch kernel (later lfd
     versions switched to squared distances);
     P is set to exactly 0 where the exponent is below -50 (negligible, and it keeps float32 denormals
     out of the kernel);
   - Sinkhorn, ``sinkhorn_iters`` rounds (columns then rows, row scalings starting at 1 in every
     iteration), on P bordered by an outlier row and column of value ``outlier_prior`` and corner
     ``outlier_prior * sqrt(n m)``, with row marginals (1, .., 1, m * outlier_frac) and column
     marginals (1, .., 1, n * outlier_frac), as lfd's ``balance_matrix``;
   - targets: from the row-normalised matrix for f, ``t_n = sum_m P_nm y_m + (1 - sum_m P_nm) f(x_n)``,
     and from the column-normalised matrix for g, ``u_m = sum_n P_nm x_n + (1 - sum_n P_nm) g(y_m)``;
   - refit f to (x, t) and g to (y, u) as unit-weight TPS fits with bending ``b_i`` and the rotation
     regulariser ``rot_coef``.

   Unit weights are what makes the batch fast (tpsopt drops the weights too): the fit matrices depend
   only on the points, so they are factorised once per cloud (``core.registration.tps.TPSSolver``) - per demo when
   the library is loaded, per scene once for the whole library. The weight a weighted fit would give
   a point is folded into its target instead: minimising ``sum_n |f(x_n) - t_n|^2`` with the blended
   target above equals minimising ``sum_n w_n |f(x_n) - y^_n|^2 + (1 - w_n) |f(x_n) - f_old(x_n)|^2``
   (``y^_n`` the correspondence-weighted mean, ``w_n`` the row mass), i.e. the weighted fit plus a
   proximal term that keeps unmatched points (outliers, missing parts) where the previous warp put them.
   (tpsopt instead used the un-normalised mean and a hard outlier cut-off.) Measured on synthetic ropes
   with noise, 20 % missing points and 10 % outliers, its errors against the true warp are the same as
   those of the classic weighted fit (rapprentice's), case by case, to within a few millimetres.
3. Cost (dimensionless, unit-box coordinates, as tpsopt's ``bidir_tps_cost``):
   ``forward_fit = sum_n |f(x_n) - t_n|^2``, ``backward_fit = sum_m |g(y_m) - u_m|^2`` for the final
   fits and their targets, ``bending_f = tr(w_f^T K w_f)``, ``bending_g`` likewise (coefficient 1, not
   the final b). ``cost`` is their sum.

One pair (``register``) is a batch of one through the same compiled kernel, so single and batch
results agree to the last bit. The kernel (``core.registration.tps_rpm_kernel``) computes in float32 (the factorisations
in float64); against a float64 implementation of the same steps costs agree to ~1e-3 relative and warps
to ~1e-7 m.

Known behaviour (synthetic 1.4 m ropes, 2.5 cm spacing, EXACT): with the full rope visible and 1 mm
noise the forward warp is recovered to ~1.5 mm (mean). With 20 % of the scene missing and 10 %
outliers the warped demo rope still lies on the scene rope (median distance ~1.5 mm), but it slides
*along* the rope by up to a few point spacings (the doubly-stochastic matching spreads the demo's
points over the fewer scene points); a larger ``outlier_frac`` reduces this only partly. From the
identity start, in-plane rotations beyond ~0.2 rad can end in a local minimum for some rope shapes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, overload

import numpy as np

from core.registration.tps import ROT_COEF, TPS, TPSSolver, as_points
from core.registration.tps_rpm_kernel import tps_rpm_bij_batch, tps_rpm_bij_batch_serial

COMPONENT_NAMES: tuple[str, str, str, str] = ("forward_fit", "backward_fit", "bending_f", "bending_g")
MIN_POINTS = 4


def loglinspace(start: float, stop: float, num: int) -> np.ndarray:
    """``num`` values from ``start`` to ``stop`` (inclusive) with a constant ratio."""
    return np.exp(np.linspace(np.log(start), np.log(stop), num))


@dataclass(frozen=True)
class RegistrationParams:
    """TPS-RPM settings. Bending and radius are annealed log-linearly over ``n_iter`` iterations;
    radii are in unit-box coordinates."""

    n_iter: int = 10
    bend_init: float = 0.1
    bend_final: float = 0.001
    rad_init: float = 0.1
    rad_final: float = 0.005
    rot_coef: tuple[float, float, float] = ROT_COEF
    outlier_prior: float = 0.1
    outlier_frac: float = 0.01
    sinkhorn_iters: int = 10

    def __post_init__(self) -> None:
        if self.n_iter < 1 or self.sinkhorn_iters < 1:
            raise ValueError("n_iter and sinkhorn_iters must be >= 1")
        for name in ("bend_init", "bend_final", "rad_init", "rad_final", "outlier_prior"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not (np.isfinite(self.outlier_frac) and self.outlier_frac > 0):
            raise ValueError(f"outlier_frac must be finite and > 0, got {self.outlier_frac}")
        rot = tuple(float(c) for c in self.rot_coef)
        if len(rot) != 3 or any(not (np.isfinite(c) and c >= 0) for c in rot):
            raise ValueError(f"rot_coef must be three finite values >= 0, got {self.rot_coef}")
        object.__setattr__(self, "rot_coef", rot)

    @property
    def bend_schedule(self) -> np.ndarray:
        return loglinspace(self.bend_init, self.bend_final, self.n_iter)

    @property
    def radius_schedule(self) -> np.ndarray:
        return loglinspace(self.rad_init, self.rad_final, self.n_iter)


# Ranking, features, margins, labeling order.
CHEAP = RegistrationParams()
# The transfer that is actually executed.
EXACT = RegistrationParams(n_iter=50, bend_init=10.0, bend_final=0.001)


@dataclass(frozen=True, eq=False)
class UnitBox:
    """``scaled = world * scale + translation``."""

    scale: float
    translation: np.ndarray

    @classmethod
    def fit(cls, x_n3: np.ndarray) -> UnitBox:
        lo, hi = x_n3.min(axis=0), x_n3.max(axis=0)
        extent = float((hi - lo).max())
        if not extent > 0:
            raise ValueError("cloud has zero extent (all points coincide)")
        scale = 1.0 / extent
        return cls(scale, -0.5 * (lo + hi) * scale)

    def apply(self, x_n3: np.ndarray) -> np.ndarray:
        return x_n3 * self.scale + self.translation

    def invert(self, u_n3: np.ndarray) -> np.ndarray:
        return (u_n3 - self.translation) / self.scale


def check_cloud(cloud: np.ndarray, name: str = "cloud") -> np.ndarray:
    """Validate a point cloud (n, 3), n >= 4, finite, distinct points; returns it as float64."""
    return as_points(cloud, name, min_points=MIN_POINTS)


def unscale_tps(tps_scaled: TPS, src: UnitBox, dst: UnitBox, x_world_n3: np.ndarray) -> TPS:
    """World warp ``p -> dst^-1(f(src(p)))`` of a TPS fit in unit-box coordinates.

    The kernel -r is homogeneous of degree 1, so this is again a TPS with the world centres.
    """
    ratio = src.scale / dst.scale
    lin = tps_scaled.lin_ag * ratio
    trans = (src.translation @ tps_scaled.lin_ag + tps_scaled.trans_g - dst.translation) / dst.scale
    return TPS(x_world_n3, tps_scaled.w_ng * ratio, lin, trans)


@dataclass(frozen=True)
class CostComponents:
    """The four registration cost terms (unit-box coordinates)."""

    forward_fit: float
    backward_fit: float
    bending_f: float
    bending_g: float

    @property
    def total(self) -> float:
        return self.forward_fit + self.backward_fit + self.bending_f + self.bending_g

    def as_array(self) -> np.ndarray:
        return np.array([self.forward_fit, self.backward_fit, self.bending_f, self.bending_g])


@dataclass(frozen=True, eq=False)
class Registration:
    """Result of bidirectional TPS-RPM; acts as the forward warp f (demo -> scene, metres).

    ``corr_nm`` (n, m) is the row-normalised correspondence of the last iteration (None when not kept).
    """

    f: TPS
    g: TPS
    cost: float
    components: CostComponents
    corr_nm: np.ndarray | None
    params: RegistrationParams = field(repr=False)

    def transform_points(self, x_ma: np.ndarray) -> np.ndarray:
        return self.f.transform_points(x_ma)

    def jacobian(self, x_ma: np.ndarray) -> np.ndarray:
        return self.f.jacobian(x_ma)

    def transform_hmats(self, hmat_t44: np.ndarray) -> np.ndarray:
        return self.f.transform_hmats(hmat_t44)


@dataclass(frozen=True, eq=False)
class _Prepared:
    """A cloud in unit-box coordinates with its unit-weight TPS solver."""

    world_n3: np.ndarray
    box: UnitBox
    solver: TPSSolver


def _prepare(cloud: np.ndarray, name: str, rot_coef: tuple[float, float, float]) -> _Prepared:
    world = check_cloud(cloud, name)
    box = UnitBox.fit(world)
    try:
        solver = TPSSolver.from_points(box.apply(world), rot_coef=rot_coef)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from err
    return _Prepared(world, box, solver)


def _pad(n: int) -> int:
    # rows start 64-byte aligned in float32 arrays
    return max(16, -(-n // 16) * 16)


class BatchRegistrar:
    """Registers one scene cloud against a fixed list of demo clouds in one compiled call.

    ``BatchRegistrar(demo_clouds, params=CHEAP)`` precomputes, per demo, the unit box and the spectral
    TPS solver (O(n^3) each). ``costs(scene)`` then factorises the scene once and runs all K
    registrations in parallel (numba ``prange``; ``parallel=False``: on the calling thread, same
    results). numba's parallel layer here is GNU OpenMP, which is not fork-safe: a process that has run
    a parallel registration must not ``fork`` workers that register too (use the "spawn" or
    "forkserver" start method, or ``parallel=False`` in such processes).
    """

    def __init__(
        self, demo_clouds: Sequence[np.ndarray], *, params: RegistrationParams = CHEAP, parallel: bool = True
    ) -> None:
        if len(demo_clouds) == 0:
            raise ValueError("BatchRegistrar needs at least one demo cloud")
        self.params = params
        self.parallel = parallel
        self._demos = [_prepare(c, f"demo_clouds[{k}]", params.rot_coef) for k, c in enumerate(demo_clouds)]
        n_k = np.array([d.world_n3.shape[0] for d in self._demos], dtype=np.int64)
        p_k = np.array([d.solver.n_reduced for d in self._demos], dtype=np.int64)
        n_pad, p_pad = _pad(int(n_k.max())), _pad(int(p_k.max()))
        n_demos = len(self._demos)
        self._x_k3n = np.zeros((n_demos, 3, n_pad), dtype=np.float32)
        self._e_kpn = np.zeros((n_demos, p_pad, n_pad), dtype=np.float32)
        self._lam_kp = np.zeros((n_demos, p_pad), dtype=np.float32)
        self._h_k3p = np.zeros((n_demos, 3, p_pad), dtype=np.float32)
        for k, demo in enumerate(self._demos):
            n, p = n_k[k], p_k[k]
            self._x_k3n[k, :, :n] = demo.solver.x_na.T
            self._e_kpn[k, :p, :n] = demo.solver.e_pn
            self._lam_kp[k, :p] = demo.solver.lam_p
            self._h_k3p[k, :, :p] = demo.solver.h_p3.T
        self._n_k = n_k
        self._p_k = p_k
        self._bend_i = params.bend_schedule.astype(np.float32)
        self._rad_i = params.radius_schedule.astype(np.float32)

    def __len__(self) -> int:
        return len(self._demos)

    @property
    def n_points(self) -> np.ndarray:
        """Points per demo cloud (K,)."""
        return self._n_k.copy()

    @overload
    def costs(self, scene_cloud: np.ndarray, *, return_components: Literal[False] = False) -> np.ndarray: ...

    @overload
    def costs(
        self, scene_cloud: np.ndarray, *, return_components: Literal[True]
    ) -> tuple[np.ndarray, np.ndarray]: ...

    def costs(
        self, scene_cloud: np.ndarray, *, return_components: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Registration cost of every demo against ``scene_cloud`` (m, 3): (K,), and with
        ``return_components`` also the components (K, 4) in the order of ``COMPONENT_NAMES``."""
        comp_k4, _vf, _vg, _scene, _corr = self._run(scene_cloud, want_corr=False)
        cost_k = comp_k4.sum(axis=1)
        return (cost_k, comp_k4) if return_components else cost_k

    def register_all(self, scene_cloud: np.ndarray, *, keep_corr: bool = True) -> list[Registration]:
        """Full registrations (warps in metres, costs, correspondences) of every demo to the scene."""
        comp_k4, vf_k3p, vg_k3s, scene, corr_knm = self._run(scene_cloud, want_corr=keep_corr)
        m = scene.world_n3.shape[0]
        out = []
        for k, demo in enumerate(self._demos):
            n, p = int(self._n_k[k]), int(self._p_k[k])
            f_scaled = demo.solver.tps_from_reduced(vf_k3p[k, :, :p].T.astype(np.float64))
            g_scaled = scene.solver.tps_from_reduced(vg_k3s[k].T.astype(np.float64))
            comps = CostComponents(*(float(c) for c in comp_k4[k]))
            out.append(Registration(
                f=unscale_tps(f_scaled, demo.box, scene.box, demo.world_n3),
                g=unscale_tps(g_scaled, scene.box, demo.box, scene.world_n3),
                cost=comps.total,
                components=comps,
                corr_nm=corr_knm[k, :n, :m].astype(np.float64) if keep_corr else None,
                params=self.params,
            ))
        return out

    def _run(
        self, scene_cloud: np.ndarray, *, want_corr: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, _Prepared, np.ndarray]:
        scene = _prepare(scene_cloud, "scene_cloud", self.params.rot_coef)
        m, s = scene.world_n3.shape[0], scene.solver.n_reduced
        m_pad, s_pad = _pad(m), _pad(s)
        y_3m = np.zeros((3, m_pad), dtype=np.float32)
        y_3m[:, :m] = scene.solver.x_na.T
        e_sm = np.zeros((s_pad, m_pad), dtype=np.float32)
        e_sm[:s, :m] = scene.solver.e_pn
        lam_s = np.zeros(s_pad, dtype=np.float32)
        lam_s[:s] = scene.solver.lam_p
        h_3s = np.zeros((3, s_pad), dtype=np.float32)
        h_3s[:, :s] = scene.solver.h_p3.T
        n_demos = len(self._demos)
        comp_k4 = np.zeros((n_demos, 4), dtype=np.float64)
        vf_k3p = np.zeros((n_demos, 3, self._e_kpn.shape[1]), dtype=np.float32)
        vg_k3s = np.zeros((n_demos, 3, s), dtype=np.float32)
        corr_shape = (n_demos, self._x_k3n.shape[2], m) if want_corr else (1, 1, 1)
        corr_knm = np.zeros(corr_shape, dtype=np.float32)
        kernel = tps_rpm_bij_batch if self.parallel else tps_rpm_bij_batch_serial
        kernel(
            self._x_k3n, self._n_k, self._e_kpn, self._p_k, self._lam_kp, self._h_k3p,
            y_3m, np.int64(m), e_sm, np.int64(s), lam_s, h_3s,
            self._bend_i, self._rad_i, float(self.params.outlier_prior), float(self.params.outlier_frac),
            np.int64(self.params.sinkhorn_iters), bool(want_corr), comp_k4, vf_k3p, vg_k3s, corr_knm,
        )
        return comp_k4, vf_k3p, vg_k3s, scene, corr_knm


def register(
    demo_cloud: np.ndarray,
    scene_cloud: np.ndarray,
    *,
    params: RegistrationParams = CHEAP,
    keep_corr: bool = True,
    parallel: bool = True,
) -> Registration:
    """Bidirectional TPS-RPM of ``demo_cloud`` (n, 3) onto ``scene_cloud`` (m, 3), both in metres.

    A batch of one: the result equals ``BatchRegistrar([demo_cloud], ...).register_all(scene_cloud)[0]``
    and that demo's entry of any batch containing it."""
    registrar = BatchRegistrar([demo_cloud], params=params, parallel=parallel)
    return registrar.register_all(scene_cloud, keep_corr=keep_corr)[0]
