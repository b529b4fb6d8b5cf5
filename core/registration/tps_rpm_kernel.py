"""Fused, compiled bidirectional TPS-RPM: one scene cloud against K demo clouds (numba, float32).

This is the inner loop of ``core.registration.registrar``; the math is documented there. All clouds are already
in unit-box coordinates and every TPS is given by its spectral solver (``core.registration.tps.TPSSolver``):
``f(X) = E^T v`` with ``v = (E t + h) / (1 + b lam)`` for targets t.

Layout: coordinates are stored structure-of-arrays, ``x_k3n[k, a, n]``, so that every inner loop runs
over a contiguous point index and vectorises. Index letters: k = demo, n = demo point, m = scene point,
p / s = reduced TPS coordinate of f / g, a = coordinate, i = iteration.

The n x m work (distances, exp, Sinkhorn, targets) dominates; it runs in float32 with a vectorisable
exp (numba has no vector exp without Intel SVML) that also avoids denormals. Each demo is independent
(``prange`` over k), so a demo's result does not depend on which other demos share the batch.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

_F32 = np.float32
_LOG2E = _F32(1.4426950408889634)
_EXP_MIN = _F32(-50.0)
_HALF = _F32(0.5)
_ONE = _F32(1.0)
_ZERO = _F32(0.0)
# Taylor coefficients of 2^f = exp(f ln 2) for |f| <= 1/2 (truncation error < 6e-9 relative)
_C1 = _F32(0.6931471805599453)
_C2 = _F32(0.2402265069591007)
_C3 = _F32(0.05550410866482158)
_C4 = _F32(0.009618129107628477)
_C5 = _F32(0.0013333558146428443)
_C6 = _F32(0.00015403530393381606)
_C7 = _F32(1.525273380405984e-05)


@intrinsic
def _float32_from_bits(typingctx, bits):
    """The float32 whose bit pattern is the low 32 bits of the integer ``bits``."""
    if not isinstance(bits, types.Integer):
        return None
    sig = types.float32(bits)

    def codegen(context, builder, signature, args):
        width = getattr(bits, "bitwidth", 64)
        low = args[0] if width == 32 else builder.trunc(args[0], ir.IntType(32))
        return builder.bitcast(low, ir.FloatType())

    return sig, codegen


@njit(inline="always", fastmath=True, cache=True)
def _exp_nonpos(x):
    """exp(x) for float32 x <= 0 (relative error < 1e-5), and exactly 0 for x < -50.

    The cut matters for speed, not accuracy: exp(-50) ~ 2e-22 is negligible next to the outlier mass
    of every row and column, while values near 1e-38 would turn the Sinkhorn products into float32
    denormals, which are ~100x slower on x86.
    """
    small = x < _EXP_MIN
    x = max(x, _EXP_MIN)
    t = x * _LOG2E
    kf = np.floor(t + _HALF)
    f = t - kf
    poly = _C7
    poly = poly * f + _C6
    poly = poly * f + _C5
    poly = poly * f + _C4
    poly = poly * f + _C3
    poly = poly * f + _C2
    poly = poly * f + _C1
    poly = poly * f + _ONE
    # 2^kf as a bit pattern: (kf + 127) << 23, computed exactly in float32 and converted to int32 so
    # that the whole function vectorises in 32-bit lanes
    bits = np.int32((kf + _F32(127.0)) * _F32(8388608.0))
    value = poly * _float32_from_bits(bits)  # type: ignore[call-arg]
    return _ZERO if small else value


@njit(inline="always", fastmath=True, cache=True)
def _warp_points(e_pn, v_3p, p, n, out_3n):
    """out[a, :n] = sum_p v[a, p] E[p, :n]   (f(X) = E^T v); one pass over E."""
    for j in range(n):
        out_3n[0, j] = _ZERO
        out_3n[1, j] = _ZERO
        out_3n[2, j] = _ZERO
    for q in range(p):
        v0 = v_3p[0, q]
        v1 = v_3p[1, q]
        v2 = v_3p[2, q]
        for j in range(n):
            e = e_pn[q, j]
            out_3n[0, j] += v0 * e
            out_3n[1, j] += v1 * e
            out_3n[2, j] += v2 * e


@njit(inline="always", fastmath=True, cache=True)
def _fit(e_pn, h_3p, lam_p, p, n, targ_3n, bend, out_v_3p):
    """v = (E t + h) / (1 + bend lam)."""
    for q in range(p):
        s0 = _ZERO
        s1 = _ZERO
        s2 = _ZERO
        for j in range(n):
            e = e_pn[q, j]
            s0 += e * targ_3n[0, j]
            s1 += e * targ_3n[1, j]
            s2 += e * targ_3n[2, j]
        shrink = _ONE / (_ONE + bend * lam_p[q])
        out_v_3p[0, q] = (s0 + h_3p[0, q]) * shrink
        out_v_3p[1, q] = (s1 + h_3p[1, q]) * shrink
        out_v_3p[2, q] = (s2 + h_3p[2, q]) * shrink


@njit(inline="always", fastmath=True, cache=True)
def _correspondence(x_3n, xw_3n, n, y_3m, yw_3m, m, scale, out_prob_nm):
    """P_nm = exp(scale (|f(x_n) - y_m| + |x_n - g(y_m)|)), scale = -1 / (2 r)."""
    for i in range(n):
        fx0 = xw_3n[0, i]
        fx1 = xw_3n[1, i]
        fx2 = xw_3n[2, i]
        x0 = x_3n[0, i]
        x1 = x_3n[1, i]
        x2 = x_3n[2, i]
        for j in range(m):
            d0 = fx0 - y_3m[0, j]
            d1 = fx1 - y_3m[1, j]
            d2 = fx2 - y_3m[2, j]
            e0 = x0 - yw_3m[0, j]
            e1 = x1 - yw_3m[1, j]
            e2 = x2 - yw_3m[2, j]
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            out_prob_nm[i, j] = _exp_nonpos(dist * scale)


@njit(inline="always", fastmath=True, cache=True)
def _sinkhorn_rows(prob_nm, n, m, c_m, row_prior, colsum_m):
    """Row update ``r_i = 1 / (sum_j P_ij c_j + row_prior)``; accumulates ``colsum_j += r_i P_ij`` for
    the next column update and returns ``sum_i r_i``. Four rows at a time, so that the dot products are
    not bound by the latency of a single accumulator chain."""
    r_sum = _ZERO
    i = 0
    while i + 4 <= n:
        s0 = _ZERO
        s1 = _ZERO
        s2 = _ZERO
        s3 = _ZERO
        for j in range(m):
            cj = c_m[j]
            s0 += prob_nm[i, j] * cj
            s1 += prob_nm[i + 1, j] * cj
            s2 += prob_nm[i + 2, j] * cj
            s3 += prob_nm[i + 3, j] * cj
        r0 = _ONE / (s0 + row_prior)
        r1 = _ONE / (s1 + row_prior)
        r2 = _ONE / (s2 + row_prior)
        r3 = _ONE / (s3 + row_prior)
        r_sum += (r0 + r1) + (r2 + r3)
        for j in range(m):
            colsum_m[j] += (r0 * prob_nm[i, j] + r1 * prob_nm[i + 1, j]) + (
                r2 * prob_nm[i + 2, j] + r3 * prob_nm[i + 3, j])
        i += 4
    while i < n:
        s0 = _ZERO
        for j in range(m):
            s0 += prob_nm[i, j] * c_m[j]
        r0 = _ONE / (s0 + row_prior)
        r_sum += r0
        for j in range(m):
            colsum_m[j] += r0 * prob_nm[i, j]
        i += 1
    return r_sum


@njit(inline="always", fastmath=True, cache=True)
def _final_row_block(prob_nm, i, m, c_m, row_prior, x_3n, xw_3n, cy_3m, out_xt_3n):
    """Forward target of row i; returns (r_i, r_i x_i) for the column accumulation."""
    s = _ZERO
    s0 = _ZERO
    s1 = _ZERO
    s2 = _ZERO
    for j in range(m):
        pij = prob_nm[i, j]
        s += pij * c_m[j]
        s0 += pij * cy_3m[0, j]
        s1 += pij * cy_3m[1, j]
        s2 += pij * cy_3m[2, j]
    ri = _ONE / (s + row_prior)
    keep = _ONE - ri * s
    out_xt_3n[0, i] = ri * s0 + keep * xw_3n[0, i]
    out_xt_3n[1, i] = ri * s1 + keep * xw_3n[1, i]
    out_xt_3n[2, i] = ri * s2 + keep * xw_3n[2, i]
    return ri, ri * x_3n[0, i], ri * x_3n[1, i], ri * x_3n[2, i]


@njit(inline="always", fastmath=True, cache=True)
def _final_rows(prob_nm, n, m, c_m, row_prior, y_3m, x_3n, xw_3n, cy_3m, out_xt_3n, acc_4m,
                want_corr, out_corr_nm):
    """Last row update. Forward targets from the row-normalised matrix P^ = diag(r) P diag(c), the
    outlier share of a row keeping the point where f puts it now:
    ``t_n = sum_m P^_nm y_m + (1 - sum_m P^_nm) f(x_n)``; and the column sums of diag(r) P [1, x] for
    the backward targets (two rows per pass over the accumulators). Returns ``sum_i r_i``."""
    for a in range(3):
        for j in range(m):
            cy_3m[a, j] = c_m[j] * y_3m[a, j]
    for a in range(4):
        for j in range(m):
            acc_4m[a, j] = _ZERO
    r_sum = _ZERO
    i = 0
    while i + 2 <= n:
        ra, ax0, ax1, ax2 = _final_row_block(prob_nm, i, m, c_m, row_prior, x_3n, xw_3n, cy_3m, out_xt_3n)
        rb, bx0, bx1, bx2 = _final_row_block(prob_nm, i + 1, m, c_m, row_prior, x_3n, xw_3n, cy_3m,
                                             out_xt_3n)
        r_sum += ra + rb
        for j in range(m):
            pa = prob_nm[i, j]
            pb = prob_nm[i + 1, j]
            acc_4m[0, j] += ra * pa + rb * pb
            acc_4m[1, j] += ax0 * pa + bx0 * pb
            acc_4m[2, j] += ax1 * pa + bx1 * pb
            acc_4m[3, j] += ax2 * pa + bx2 * pb
        i += 2
    if i < n:
        ra, ax0, ax1, ax2 = _final_row_block(prob_nm, i, m, c_m, row_prior, x_3n, xw_3n, cy_3m, out_xt_3n)
        r_sum += ra
        for j in range(m):
            pa = prob_nm[i, j]
            acc_4m[0, j] += ra * pa
            acc_4m[1, j] += ax0 * pa
            acc_4m[2, j] += ax1 * pa
            acc_4m[3, j] += ax2 * pa
    if want_corr:
        for i in range(n):
            ri = _ONE / (_row_dot(prob_nm, i, m, c_m) + row_prior)
            for j in range(m):
                out_corr_nm[i, j] = ri * prob_nm[i, j] * c_m[j]
    return r_sum


@njit(inline="always", fastmath=True, cache=True)
def _row_dot(prob_nm, i, m, c_m):
    s = _ZERO
    for j in range(m):
        s += prob_nm[i, j] * c_m[j]
    return s


@njit(inline="always", fastmath=True, cache=True)
def _backward_targets(acc_4m, m, col_prior, yw_3m, out_yt_3m):
    """Backward targets from the column-normalised matrix (one more column half-step):
    ``u_m = sum_n P~_nm x_n + (1 - sum_n P~_nm) g(y_m)``."""
    for j in range(m):
        cj = _ONE / (acc_4m[0, j] + col_prior)
        keep = _ONE - cj * acc_4m[0, j]
        out_yt_3m[0, j] = cj * acc_4m[1, j] + keep * yw_3m[0, j]
        out_yt_3m[1, j] = cj * acc_4m[2, j] + keep * yw_3m[1, j]
        out_yt_3m[2, j] = cj * acc_4m[3, j] + keep * yw_3m[2, j]


@njit(inline="always", fastmath=True, cache=True)
def _sq_residual(w_3n, t_3n, n):
    total = 0.0
    for a in range(3):
        for j in range(n):
            d = np.float64(w_3n[a, j]) - np.float64(t_3n[a, j])
            total += d * d
    return total


@njit(inline="always", fastmath=True, cache=True)
def _bending(lam_p, v_3p, p):
    """tr(w^T K w) = sum_p lam_p |v_p|^2."""
    total = 0.0
    for q in range(p):
        v0 = np.float64(v_3p[0, q])
        v1 = np.float64(v_3p[1, q])
        v2 = np.float64(v_3p[2, q])
        total += np.float64(lam_p[q]) * (v0 * v0 + v1 * v1 + v2 * v2)
    return total


@njit(fastmath=True, cache=True)
def _register_one(
    x_3n, n, ef_pn, pf, lamf_p, hf_3p,
    y_3m, m, eg_sm, pg, lamg_s, hg_3s,
    bend_i, rad_i, outlier_prior, outlier_frac, sinkhorn_iters,
    want_corr, out_comp_4, out_vf_3p, out_vg_3s, out_corr_nm,
):
    """One demo against the scene; see ``tps_rpm_bij_batch``."""
    n_iter = bend_i.shape[0]
    prior = _F32(outlier_prior)
    # Sinkhorn on [[P, prior], [prior, corner]], row marginals (1, .., 1, m frac), column marginals
    # (1, .., 1, n frac); row scalings r (r_out for the outlier row), column scalings c (c_out).
    corner = prior * _F32(np.sqrt(n * m))
    row_out_mass = _F32(m * outlier_frac)
    col_out_mass = _F32(n * outlier_frac)

    prob_nm = np.empty((n, m), dtype=np.float32)
    xw_3n = np.empty((3, n), dtype=np.float32)
    xt_3n = np.empty((3, n), dtype=np.float32)
    yw_3m = np.empty((3, m), dtype=np.float32)
    yt_3m = np.empty((3, m), dtype=np.float32)
    vf_3p = np.zeros((3, pf), dtype=np.float32)
    vg_3s = np.zeros((3, pg), dtype=np.float32)
    c_m = np.empty(m, dtype=np.float32)
    acc_4m = np.empty((4, m), dtype=np.float32)
    cy_3m = np.empty((3, m), dtype=np.float32)

    for it in range(n_iter):
        if it == 0:  # f and g start as the identity in unit-box coordinates
            for a in range(3):
                for j in range(n):
                    xw_3n[a, j] = x_3n[a, j]
                for j in range(m):
                    yw_3m[a, j] = y_3m[a, j]
        else:
            _warp_points(ef_pn, vf_3p, pf, n, xw_3n)
            _warp_points(eg_sm, vg_3s, pg, m, yw_3m)
        _correspondence(x_3n, xw_3n, n, y_3m, yw_3m, m, _F32(-0.5) / rad_i[it], prob_nm)

        # rounds of (columns, then rows); r starts at 1
        for j in range(m):
            acc_4m[0, j] = _ZERO
        for i in range(n):
            for j in range(m):
                acc_4m[0, j] += prob_nm[i, j]
        r_sum = _F32(n)
        r_out = _ONE
        for rnd in range(sinkhorn_iters):
            c_sum = _ZERO
            for j in range(m):
                c_m[j] = _ONE / (acc_4m[0, j] + prior * r_out)
                c_sum += c_m[j]
            c_out = col_out_mass / (prior * r_sum + corner * r_out)
            if rnd < sinkhorn_iters - 1:
                for j in range(m):
                    acc_4m[0, j] = _ZERO
                r_sum = _sinkhorn_rows(prob_nm, n, m, c_m, prior * c_out, acc_4m[0])
            else:
                r_sum = _final_rows(prob_nm, n, m, c_m, prior * c_out, y_3m, x_3n, xw_3n, cy_3m, xt_3n,
                                    acc_4m, want_corr and it == n_iter - 1, out_corr_nm)
            r_out = row_out_mass / (prior * c_sum + corner * c_out)
        _backward_targets(acc_4m, m, prior * r_out, yw_3m, yt_3m)

        _fit(ef_pn, hf_3p, lamf_p, pf, n, xt_3n, bend_i[it], vf_3p)
        _fit(eg_sm, hg_3s, lamg_s, pg, m, yt_3m, bend_i[it], vg_3s)

    # cost of the final fits against their own targets (in unit-box coordinates)
    _warp_points(ef_pn, vf_3p, pf, n, xw_3n)
    _warp_points(eg_sm, vg_3s, pg, m, yw_3m)
    out_comp_4[0] = _sq_residual(xw_3n, xt_3n, n)
    out_comp_4[1] = _sq_residual(yw_3m, yt_3m, m)
    out_comp_4[2] = _bending(lamf_p, vf_3p, pf)
    out_comp_4[3] = _bending(lamg_s, vg_3s, pg)
    for a in range(3):
        for q in range(pf):
            out_vf_3p[a, q] = vf_3p[a, q]
        for q in range(pg):
            out_vg_3s[a, q] = vg_3s[a, q]


@njit(parallel=True, fastmath=True, cache=True)
def tps_rpm_bij_batch(
    x_k3n, n_k, ef_kpn, pf_k, lamf_kp, hf_k3p,
    y_3m, m, eg_sm, pg, lamg_s, hg_3s,
    bend_i, rad_i, outlier_prior, outlier_frac, sinkhorn_iters,
    want_corr, out_comp_k4, out_vf_k3p, out_vg_k3s, out_corr_knm,
):
    """Register the scene y against every demo k; results are written into the ``out_*`` arrays.

    out_comp_k4[k] = (forward fit, backward fit, bending f, bending g), float64.
    out_vf_k3p / out_vg_k3s: reduced TPS solutions of f (demo -> scene) and g (scene -> demo).
    out_corr_knm[k, :n, :m] (when want_corr): row-normalised correspondence of the last iteration.
    """
    n_demos = x_k3n.shape[0]
    for k in prange(n_demos):
        corr_nm = out_corr_knm[k] if want_corr else out_corr_knm[0]  # else: a (1, 1, 1) placeholder
        _register_one(
            x_k3n[k], n_k[k], ef_kpn[k], pf_k[k], lamf_kp[k], hf_k3p[k],
            y_3m, m, eg_sm, pg, lamg_s, hg_3s,
            bend_i, rad_i, outlier_prior, outlier_frac, sinkhorn_iters,
            want_corr, out_comp_k4[k], out_vf_k3p[k], out_vg_k3s[k], corr_nm,
        )


@njit(fastmath=True, cache=True)
def tps_rpm_bij_batch_serial(
    x_k3n, n_k, ef_kpn, pf_k, lamf_kp, hf_k3p,
    y_3m, m, eg_sm, pg, lamg_s, hg_3s,
    bend_i, rad_i, outlier_prior, outlier_frac, sinkhorn_iters,
    want_corr, out_comp_k4, out_vf_k3p, out_vg_k3s, out_corr_knm,
):
    """``tps_rpm_bij_batch`` on the calling thread only: no threading layer (GNU OpenMP is not
    fork-safe), for processes that are forked or that parallelise at a higher level."""
    for k in range(x_k3n.shape[0]):
        corr_nm = out_corr_knm[k] if want_corr else out_corr_knm[0]
        _register_one(
            x_k3n[k], n_k[k], ef_kpn[k], pf_k[k], lamf_kp[k], hf_k3p[k],
            y_3m, m, eg_sm, pg, lamg_s, hg_3s,
            bend_i, rad_i, outlier_prior, outlier_frac, sinkhorn_iters,
            want_corr, out_comp_k4[k], out_vf_k3p[k], out_vg_k3s[k], corr_nm,
        )
