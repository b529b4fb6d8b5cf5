"""Thin-plate splines in 3-D: fit, evaluate, Jacobian, bending cost, pose transfer.

A TPS maps R^3 -> R^3 as ``f(x) = K(x, X) w + x B + c`` with the 3-D kernel ``K(r) = -r`` (rapprentice's
convention: the linear part acts on row vectors, ``lin_ag`` = B). It is fit by minimising

    sum_n wt_n |f(x_n) - y_n|^2  +  bend * tr(w^T K w)  +  sum_a rot_a |B_a - e_a|^2
    subject to  1^T w = 0,  X^T w = 0,

where B_a is the row of B that says where input axis a goes. The per-axis rotation regulariser keeps the
linear part near the identity; docs/design.md §6 uses ``ROT_COEF = (1e-4, 1e-4, 1e-1)``: in-plane motion is
cheap, tilting the table's z axis is expensive. It also makes the fit well posed for coplanar or
collinear points.

Solving: parameters ``theta = [c; B; w]`` ((n+4) x 3); ``Q = [1, X, K]`` so that ``f(X) = Q theta``.
The constraints are removed by ``theta = N z`` with ``N = blockdiag(I_4, null([1 X]^T))``.

Index letters: n = spline centre / source point, m = query point, t = frame, a = input coordinate,
g = output coordinate, p = reduced (constraint-free) coordinate, q = row of theta (n + 4).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.spatial.distance

ROT_COEF: tuple[float, float, float] = (1e-4, 1e-4, 1e-1)

# Multi-threaded BLAS is 3x slower on ~150-point factorisations on an idle 2-core machine and 10-20x
# slower when the other core is busy (threads spin-wait); these sizes run single-threaded.
_SINGLE_THREAD_MAX_POINTS = 500
_blas_controller: Any = None


@contextlib.contextmanager
def _single_thread_blas() -> Iterator[None]:
    """Limit BLAS/LAPACK to one thread (needs the optional ``threadpoolctl``; a no-op without it)."""
    global _blas_controller
    if _blas_controller is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _blas_controller = False
        else:
            _blas_controller = ThreadpoolController()
    if _blas_controller is False:
        yield
        return
    with _blas_controller.limit(limits=1, user_api="blas"):
        yield


def as_points(x: np.ndarray, name: str, *, min_points: int = 1) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if arr.shape[0] < min_points:
        raise ValueError(f"{name} needs at least {min_points} points, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _rot_coef_array(rot_coef: float | Sequence[float]) -> np.ndarray:
    rot = np.broadcast_to(np.asarray(rot_coef, dtype=np.float64), (3,)).copy()
    if np.any(rot < 0) or not np.all(np.isfinite(rot)):
        raise ValueError(f"rot_coef must be finite and >= 0, got {rot_coef}")
    return rot


def tps_kernel(x_na: np.ndarray, y_ma: np.ndarray | None = None) -> np.ndarray:
    """Kernel matrix ``K_nm = -|x_n - y_m|`` (``y = x`` when omitted)."""
    y = x_na if y_ma is None else y_ma
    if len(x_na) == 0 or len(y) == 0:
        return np.zeros((len(x_na), len(y)))
    return -scipy.spatial.distance.cdist(x_na, y)


def orthonormalize_rotations(mat_n33: np.ndarray) -> np.ndarray:
    """Turn near-rotations into rotations, keeping the z column (docs/design.md §6).

    z = normalise(z), y = normalise(z x x), x = y x z. The gripper's approach axis (z) is what the
    warp should preserve most faithfully. Where x is (numerically) parallel to z the cross product is
    undefined; those frames fall back to the nearest rotation (polar decomposition).
    """
    mat = np.asarray(mat_n33, dtype=np.float64)
    if mat.ndim != 3 or mat.shape[1:] != (3, 3):
        raise ValueError(f"mat_n33 must have shape (n, 3, 3), got {mat.shape}")
    x_n3, z_n3 = mat[:, :, 0], mat[:, :, 2]
    z_norm = np.linalg.norm(z_n3, axis=1)
    y_n3 = np.cross(z_n3, x_n3)
    y_norm = np.linalg.norm(y_n3, axis=1)
    ok = (z_norm > 0) & (y_norm > 1e-9 * z_norm * np.linalg.norm(x_n3, axis=1))
    out = np.empty_like(mat)
    z_ok = z_n3[ok] / z_norm[ok, None]
    y_ok = y_n3[ok] / y_norm[ok, None]
    out[ok, :, 0] = np.cross(y_ok, z_ok)
    out[ok, :, 1] = y_ok
    out[ok, :, 2] = z_ok
    for i in np.flatnonzero(~ok):
        u, _s, vt = np.linalg.svd(mat[i])
        rot = u @ vt
        if np.linalg.det(rot) < 0:
            u[:, -1] *= -1
            rot = u @ vt
        out[i] = rot
    return out


@dataclass(frozen=True, eq=False)
class TPS:
    """``f(x) = K(x, x_na) w_ng + x lin_ag + trans_g``; centres ``x_na`` (n, 3), ``w_ng`` (n, 3),
    ``lin_ag`` (3, 3), ``trans_g`` (3,)."""

    x_na: np.ndarray
    w_ng: np.ndarray
    lin_ag: np.ndarray
    trans_g: np.ndarray

    def __post_init__(self) -> None:
        x = np.asarray(self.x_na, dtype=np.float64).reshape(-1, 3)
        w = np.asarray(self.w_ng, dtype=np.float64)
        lin = np.asarray(self.lin_ag, dtype=np.float64)
        trans = np.asarray(self.trans_g, dtype=np.float64)
        if w.shape != x.shape:
            raise ValueError(f"w_ng must have shape {x.shape}, got {w.shape}")
        if lin.shape != (3, 3) or trans.shape != (3,):
            raise ValueError(f"lin_ag must be (3, 3) and trans_g (3,), got {lin.shape} and {trans.shape}")
        for name, arr in (("x_na", x), ("w_ng", w), ("lin_ag", lin), ("trans_g", trans)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def identity(cls) -> TPS:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.eye(3), np.zeros(3))

    @classmethod
    def from_theta(cls, x_na: np.ndarray, theta_q3: np.ndarray) -> TPS:
        """From stacked parameters ``theta = [trans; lin; w]`` ((n + 4), 3)."""
        return cls(x_na, theta_q3[4:], theta_q3[1:4], theta_q3[0])

    @property
    def theta_q3(self) -> np.ndarray:
        return np.concatenate([self.trans_g[None], self.lin_ag, self.w_ng])

    def transform_points(self, x_ma: np.ndarray) -> np.ndarray:
        """f(x) for points ``x_ma`` (m, 3) -> (m, 3)."""
        x = as_points(x_ma, "x_ma", min_points=0)
        return tps_kernel(x, self.x_na) @ self.w_ng + x @ self.lin_ag + self.trans_g

    def jacobian(self, x_ma: np.ndarray) -> np.ndarray:
        """Jacobian ``J[m, g, a] = d f_g / d x_a`` at ``x_ma`` (m, 3) -> (m, 3, 3).

        The kernel's gradient -(x - x_n)/|x - x_n| is taken as 0 exactly at a centre (its cone tip).
        """
        x = as_points(x_ma, "x_ma", min_points=0)
        diff_mna = x[:, None, :] - self.x_na[None, :, :]
        dist_mn = -tps_kernel(x, self.x_na)
        unit_mna = np.divide(diff_mna, dist_mn[:, :, None], out=np.zeros_like(diff_mna),
                             where=dist_mn[:, :, None] > 0)
        return self.lin_ag.T[None] - np.einsum("mna,ng->mga", unit_mna, self.w_ng)

    def transform_hmats(self, hmat_t44: np.ndarray) -> np.ndarray:
        """Warp poses (T, 4, 4): origin through f, rotation through J_f then ``orthonormalize_rotations``."""
        hmat = np.asarray(hmat_t44, dtype=np.float64)
        if hmat.ndim != 3 or hmat.shape[1:] != (4, 4):
            raise ValueError(f"hmat_t44 must have shape (T, 4, 4), got {hmat.shape}")
        pos_t3 = hmat[:, :3, 3]
        out = np.zeros_like(hmat)
        out[:, :3, 3] = self.transform_points(pos_t3)
        out[:, :3, :3] = orthonormalize_rotations(self.jacobian(pos_t3) @ hmat[:, :3, :3])
        out[:, 3, 3] = 1.0
        return out

    def bending_cost(self) -> float:
        """tr(w^T K w) (>= 0 for a constrained fit), in this spline's own coordinates."""
        return float(np.einsum("ng,nm,mg->", self.w_ng, tps_kernel(self.x_na), self.w_ng))


def _null_basis(x_na: np.ndarray) -> np.ndarray:
    """N = blockdiag(I_4, null([1 X]^T)) ((n + 4) x p): theta = N z satisfies the TPS constraints.

    The rank of [1 X] is determined numerically, so coplanar (rank 3) and collinear (rank 2) point sets
    keep their full set of non-affine degrees of freedom.
    """
    n = x_na.shape[0]
    affine_n4 = np.c_[np.ones(n), x_na]
    u, s, _vt = np.linalg.svd(affine_n4, full_matrices=True)
    rank = int(np.sum(s > s[0] * 1e-10))
    null_nk = u[:, rank:]
    basis = np.zeros((n + 4, 4 + null_nk.shape[1]))
    basis[:4, :4] = np.eye(4)
    basis[4:, 4:] = null_nk
    return basis


def _check_distinct(x_na: np.ndarray, name: str) -> np.ndarray:
    """Raise on (near-)duplicate points; returns the kernel matrix ``K_nn``."""
    k_nn = tps_kernel(x_na)
    if len(x_na) > 1:
        dist = -k_nn + np.diag(np.full(len(x_na), np.inf))
        extent = float(np.ptp(x_na, axis=0).max())
        if dist.min() <= 1e-9 * max(extent, 1e-300):
            i, j = np.unravel_index(np.argmin(dist), dist.shape)
            raise ValueError(f"{name} has duplicate points ({i} and {j}); a TPS needs distinct centres")
    return k_nn


def fit_tps(
    x_na: np.ndarray,
    y_ng: np.ndarray,
    *,
    bend_coef: float,
    rot_coef: float | Sequence[float] = ROT_COEF,
    wt_n: np.ndarray | None = None,
) -> TPS:
    """Fit a TPS from ``x_na`` (n, 3) to targets ``y_ng`` (n, 3) with point weights ``wt_n`` (n,) >= 0.

    Minimises the objective in the module docstring exactly (a dense (n+4)-sized solve).
    """
    x = as_points(x_na, "x_na", min_points=1)
    y = as_points(y_ng, "y_ng", min_points=1)
    if y.shape != x.shape:
        raise ValueError(f"y_ng must have shape {x.shape}, got {y.shape}")
    if not (np.isfinite(bend_coef) and bend_coef >= 0):
        raise ValueError(f"bend_coef must be finite and >= 0, got {bend_coef}")
    n = x.shape[0]
    wt = np.ones(n) if wt_n is None else np.asarray(wt_n, dtype=np.float64)
    if wt.shape != (n,) or np.any(wt < 0) or not np.all(np.isfinite(wt)):
        raise ValueError(f"wt_n must be a finite, non-negative ({n},) array")
    rot = _rot_coef_array(rot_coef)
    k_nn = _check_distinct(x, "x_na")
    limit = _single_thread_blas() if n <= _SINGLE_THREAD_MAX_POINTS else contextlib.nullcontext()
    with limit:
        return _fit_weighted(x, y, k_nn, bend_coef, rot, wt)


def _fit_weighted(
    x: np.ndarray, y: np.ndarray, k_nn: np.ndarray, bend_coef: float, rot: np.ndarray, wt: np.ndarray
) -> TPS:
    n = x.shape[0]
    q_nq = np.c_[np.ones(n), x, k_nn]
    basis = _null_basis(x)
    qn = q_nq @ basis
    lhs = qn.T @ (wt[:, None] * qn)
    lhs += bend_coef * basis[4:].T @ k_nn @ basis[4:]
    lhs += basis[1:4].T @ (rot[:, None] * basis[1:4])
    rhs = qn.T @ (wt[:, None] * y) + basis[1:4].T @ np.diag(rot)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", scipy.linalg.LinAlgWarning)
            z = scipy.linalg.solve(lhs, rhs, assume_a="sym")
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgWarning) as err:
        raise ValueError(
            "TPS fit is singular or ill-conditioned: coplanar/collinear points need rot_coef > 0, and "
            "enough points need positive weight"
        ) from err
    return TPS.from_theta(x, basis @ z)


@dataclass(frozen=True, eq=False)
class TPSSolver:
    """Unit-weight TPS fits from fixed centres ``x_na`` for any target and any bending coefficient.

    With unit weights the normal matrix is ``H_b = H_0 + b Kt`` (``H_0`` = data + rotation terms, ``Kt``
    = bending). In reduced coordinates both are diagonalised at once: ``G^T H_0 G = I`` and
    ``G^T Kt G = diag(lam_p)``, so for every ``b``

        theta = G diag(1 / (1 + b lam)) (E y + h),   E = G^T Q^T (p, n),  h = G^T R (p, 3)

    and ``f(X) = E^T v``, ``tr(w^T K w) = sum_p lam_p |v_p|^2`` with ``v = diag(1/(1 + b lam)) (E y + h)``.
    One Cholesky + one symmetric eigendecomposition per point set replace a solve per bending value
    (tpsopt instead precomputed one projection matrix per bending value).
    """

    x_na: np.ndarray
    rot_coef: np.ndarray
    g_qp: np.ndarray
    e_pn: np.ndarray
    lam_p: np.ndarray
    h_p3: np.ndarray

    @classmethod
    def from_points(cls, x_na: np.ndarray, *, rot_coef: float | Sequence[float] = ROT_COEF) -> TPSSolver:
        x = as_points(x_na, "x_na", min_points=1)
        rot = _rot_coef_array(rot_coef)
        k_nn = _check_distinct(x, "x_na")
        limit = _single_thread_blas() if x.shape[0] <= _SINGLE_THREAD_MAX_POINTS else contextlib.nullcontext()
        with limit:
            return cls._factorise(x, k_nn, rot)

    @classmethod
    def _factorise(cls, x: np.ndarray, k_nn: np.ndarray, rot: np.ndarray) -> TPSSolver:
        n = x.shape[0]
        basis = _null_basis(x)
        qn = np.c_[np.ones(n), x] @ basis[:4] + k_nn @ basis[4:]
        h0 = qn.T @ qn + basis[1:4].T @ (rot[:, None] * basis[1:4])
        bend = basis[4:].T @ k_nn @ basis[4:]
        try:
            chol = np.linalg.cholesky(h0)
        except np.linalg.LinAlgError:
            chol = None
        pivots = np.abs(np.diag(chol)) if chol is not None else np.zeros(1)
        if chol is None or pivots.min() ** 2 < 1e-13 * pivots.max() ** 2:
            raise ValueError(
                "TPS normal matrix is singular: coplanar or collinear points need rot_coef > 0 on the "
                "axes they do not span"
            )
        # M = L^-1 Kt L^-T, symmetric PSD
        tmp = scipy.linalg.solve_triangular(chol, bend, lower=True)
        m_pp = scipy.linalg.solve_triangular(chol, tmp.T, lower=True)
        m_pp = 0.5 * (m_pp + m_pp.T)
        lam, vec = np.linalg.eigh(m_pp)
        lam = np.clip(lam, 0.0, None)
        g_pp = scipy.linalg.solve_triangular(chol, vec, lower=True, trans="T")
        g_qp = basis @ g_pp
        e_pn = (qn @ g_pp).T
        h_p3 = g_qp[1:4].T * rot[None, :]
        return cls(x, rot, g_qp, e_pn, lam, h_p3)

    @property
    def n_reduced(self) -> int:
        return int(self.lam_p.shape[0])

    def reduced_solution(self, y_ng: np.ndarray, bend_coef: float) -> np.ndarray:
        """v (p, 3) for targets ``y_ng`` (n, 3)."""
        return (self.e_pn @ y_ng + self.h_p3) / (1.0 + bend_coef * self.lam_p)[:, None]

    def tps_from_reduced(self, v_p3: np.ndarray) -> TPS:
        return TPS.from_theta(self.x_na, self.g_qp @ v_p3)

    def fit(self, y_ng: np.ndarray, *, bend_coef: float) -> TPS:
        """Same result as ``fit_tps(x_na, y_ng, bend_coef=..., rot_coef=self.rot_coef)``."""
        y = as_points(y_ng, "y_ng", min_points=1)
        if y.shape != self.x_na.shape:
            raise ValueError(f"y_ng must have shape {self.x_na.shape}, got {y.shape}")
        return self.tps_from_reduced(self.reduced_solution(y, bend_coef))
