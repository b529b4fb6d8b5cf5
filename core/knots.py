"""Crossings and knot classification of a rope given as a polyline of node positions.

Index letters: n = rope node, g = node of the projected polyline (consecutive nodes that coincide
on the table plane are merged), s = segment (from node s to node s + 1), c = crossing, q = query
segment (pieces of candidate closing arcs), k = candidate closing direction.

Method (DESIGN §4):

1. Project the nodes along world z onto the table plane. Consecutive nodes that coincide there
   (duplicates, vertical pieces) are merged; the segments around them keep their own end heights.
   A tiny deterministic jitter (1e-9 of the rope's extent, fixed per node index) then puts the
   projection in general position, so crossings exactly at nodes and collinear overlaps need no
   special cases; it moves the rope far less than any physical gap between strands, so it never
   changes the knot. If rounding still yields a diagram no planar curve has (detected by Gauss's
   parity condition and by Alexander(1) = +-1; seen only for contrived input such as several
   non-consecutive nodes on one grid point), the analysis is redone with larger jitters (up to
   1e-3 of the extent, still below a rope's thickness).
2. Intersect every pair of non-adjacent segments (vectorised orientation tests; a node exactly on
   a line counts as lying on its left, consistently for both segments that share the node).
   Over/under is decided by the linearly interpolated heights (exact ties: the later segment is
   over, so a perfectly flat rope counts as unknotted), the sign is the usual right-hand rule seen
   from above (+z).
3. Close the rope with an arc that goes straight up from the last node, across above everything,
   and down to the first node. In projection this is any planar path between the ends passing
   *over* every strand it meets; we take the cheapest of the straight segment between the ends and
   pairs of parallel rays leaving both ends in a common direction, joined far outside the rope.
4. Simplify the signed Gauss code of the closed diagram (Reidemeister I kinks, Reidemeister II
   overlays), then compute the Alexander polynomial from the Alexander (Fox/Wirtinger) matrix.
   Its (n-1)-minor is a polynomial of degree < n whose coefficients are bounded by 4^(n-1), so it
   is evaluated exactly at t = 2^(2n) with fraction-free Bareiss elimination on Python ints and
   read back digit by digit (Kronecker substitution): exact for any number of crossings.

The knot type is read off the normalised Alexander polynomial (lowest power 0, leading coefficient
positive): 1 -> unknot, t^2 - t + 1 -> overhand (trefoil, either chirality), t^2 - 3t + 1 ->
figure-eight, anything else -> "other" (composites such as the granny/square knot, 5_1, 5_2, ...).
Caveat: the Alexander polynomial does not tell the chirality and is 1 for a few exotic knots (11+
crossings, e.g. Kinoshita-Terasaka), irrelevant for ropes on a table.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

KnotType = Literal["unknot", "overhand", "figure_eight", "other"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
Pass = tuple[int, bool]  # one passage through a crossing: (crossing id, is over)

UNKNOT_ALEXANDER: tuple[int, ...] = (1,)
TREFOIL_ALEXANDER: tuple[int, ...] = (1, -1, 1)
FIGURE_EIGHT_ALEXANDER: tuple[int, ...] = (1, -3, 1)
_KNOT_TYPES: dict[tuple[int, ...], KnotType] = {
    UNKNOT_ALEXANDER: "unknot",
    TREFOIL_ALEXANDER: "overhand",
    FIGURE_EIGHT_ALEXANDER: "figure_eight",
}

# Jitter of the projection, as a fraction of the rope's extent, and its seed. Later entries are
# fallbacks for numerically degenerate input (e.g. several non-consecutive nodes on one point),
# used only when the diagram found with the previous one is inconsistent.
_JITTER_ATTEMPTS = ((1e-9, 0), (1e-6, 1), (1e-4, 2), (1e-3, 3))
_MERGE_REL = 1e-7  # consecutive nodes closer than this (of the extent) on the table are merged
_RAY_MIN_SEPARATION_REL = 1e-7  # parallel closing rays closer than this (of the extent): unsafe
_ROW_CHUNK = 512  # segments per block in the all-pairs test (bounds memory for very long ropes)
_N_DIRECTIONS = 16
_ANGLES_K = 2.0 * np.pi * np.arange(_N_DIRECTIONS) / _N_DIRECTIONS + 0.3  # off-axis on purpose
_DIRECTIONS_K2 = np.stack([np.cos(_ANGLES_K), np.sin(_ANGLES_K)], axis=1)


@dataclass(frozen=True)
class Crossing:
    """A crossing of the projected rope with itself.

    Segment ``i`` joins nodes ``i`` and ``i + 1``; ``j >= i + 2``. ``s_i``, ``s_j`` in [0, 1] are the
    crossing's fractions along the two segments, ``over`` is ``i`` or ``j``, ``sign`` is +1 for a
    right-handed crossing seen from above (over direction x under direction points up), and
    ``position`` is the crossing point on the table plane (x, y).
    """

    i: int
    j: int
    s_i: float
    s_j: float
    over: int
    sign: int
    position: tuple[float, float]

    @property
    def i_over(self) -> bool:
        return self.over == self.i


@dataclass(frozen=True)
class KnotAnalysis:
    """Knot classification of a rope closed over the top.

    ``n_crossings``: crossings of the rope with itself (before closing). ``n_closure_crossings``:
    crossings of the chosen closing arc with the rope. ``reduced_crossings``: crossings left in the
    closed diagram after Reidemeister I/II simplification, described by ``gauss_code`` (walking
    along the rope from its first node: +c over crossing c, -c under, labels 1..n) and
    ``crossing_signs`` (sign of crossing c at index c - 1). ``alexander``: coefficients of the
    Alexander polynomial from t^0 up, normalised (lowest power 0, positive leading coefficient;
    symmetric). ``determinant`` = |Alexander(-1)|.
    """

    knot_type: KnotType
    n_crossings: int
    n_closure_crossings: int
    reduced_crossings: int
    alexander: tuple[int, ...]
    determinant: int
    gauss_code: tuple[int, ...]
    crossing_signs: tuple[int, ...]
    invariant: str = "alexander"


# ----------------------------------------------------------------------------------------------
# Public API


def find_crossings(nodes_n3: npt.ArrayLike) -> list[Crossing]:
    """Crossings of the rope with itself in projection along z, ordered by (i, j).

    Segments of zero length on the table (duplicate nodes, vertical pieces) never cross anything;
    the crossing is reported on the real segment next to them.
    """
    x_n3 = _validated(nodes_n3)
    proj = _projected(x_n3)
    rc = _rope_crossings(proj)
    out = []
    for c in range(len(rc.i_c)):
        i, j = int(proj.segment_s[rc.i_c[c]]), int(proj.segment_s[rc.j_c[c]])
        s_i = float(rc.s_i_c[c])
        p_2 = x_n3[i, :2] + s_i * (x_n3[i + 1, :2] - x_n3[i, :2])
        out.append(
            Crossing(
                i=i,
                j=j,
                s_i=s_i,
                s_j=float(rc.s_j_c[c]),
                over=i if rc.i_over_c[c] else j,
                sign=int(rc.sign_c[c]),
                position=(float(p_2[0]), float(p_2[1])),
            )
        )
    return out


def crossing_count(nodes_n3: npt.ArrayLike) -> int:
    """Number of crossings of the rope with itself in projection along z."""
    return len(_rope_pairs(_projected(_validated(nodes_n3)).xy_g2)[0])


def analyze(nodes_n3: npt.ArrayLike) -> KnotAnalysis:
    """Classify the knot of the rope ``nodes_n3`` (N, 3), closed by an arc above everything."""
    x_n3 = _validated(nodes_n3)
    for jitter_rel, seed in _JITTER_ATTEMPTS:
        try:
            return _analyze(_projected(x_n3, jitter_rel=jitter_rel, seed=seed))
        except _InconsistentDiagram:
            continue
    raise RuntimeError("rope too degenerate to classify: crossing diagram inconsistent after all jitters")


class _InconsistentDiagram(RuntimeError):
    """Floating-point crossing tests produced a diagram no planar curve has."""


def _analyze(proj: _Projection) -> KnotAnalysis:
    rc = _rope_crossings(proj)
    n_rope = len(rc.i_c)
    closure = _closure_crossings(proj.xy_g2, proj.scale)
    n_closure = len(closure.s_c)
    seq: list[Pass] = []
    signs: list[int] = []
    if n_rope + n_closure > 0:
        seq, signs = _closed_gauss_code(rc, closure, n_segments=len(proj.xy_g2) - 1)
        seq = _simplify(seq, cyclic=True)
    labels, gauss, sign_by_label = _relabel(seq, signs)
    alexander = _alexander(gauss, sign_by_label)
    determinant = abs(sum(c * (-1) ** p for p, c in enumerate(alexander)))
    return KnotAnalysis(
        knot_type=_KNOT_TYPES.get(alexander, "other"),
        n_crossings=n_rope,
        n_closure_crossings=n_closure,
        reduced_crossings=labels,
        alexander=alexander,
        determinant=determinant,
        gauss_code=tuple(gauss),
        crossing_signs=tuple(sign_by_label),
    )


def knot_type(nodes_n3: npt.ArrayLike) -> KnotType:
    """Knot type of the rope closed over the top: "unknot", "overhand", "figure_eight" or "other"."""
    return analyze(nodes_n3).knot_type


def matches_overhand_pattern(nodes_n3: npt.ArrayLike) -> bool:
    """The original system's crossing-pattern test, kept as a cross-check.

    Along the open rope (no closure), after removing Reidemeister I twists and II overlays, an
    overhand knot shows exactly 6 passes, alternating over/under, with crossing k met again at
    pass k + 3. It misses knots whose tails cross the core (use :func:`knot_type`).
    """
    rc = _rope_crossings(_projected(_validated(nodes_n3)))
    seg = np.concatenate([rc.i_c, rc.j_c])
    param = np.concatenate([rc.s_i_c, rc.s_j_c])
    cid = np.concatenate([np.arange(len(rc.i_c))] * 2)
    over = np.concatenate([rc.i_over_c, ~rc.i_over_c])
    order = np.lexsort((param, seg))
    seq = _simplify(list(zip(cid[order].tolist(), over[order].tolist(), strict=True)), cyclic=False)
    if len(seq) != 6:
        return False
    alternating = all(seq[p][1] != seq[p + 1][1] for p in range(5))
    return alternating and all(seq[p][0] == seq[p + 3][0] for p in range(3))


# ----------------------------------------------------------------------------------------------
# Geometry


def _validated(nodes_n3: npt.ArrayLike) -> FloatArray:
    try:
        x_n3 = np.asarray(nodes_n3, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"nodes must be an (N, 3) array of numbers: {err}") from err
    if x_n3.ndim != 2 or x_n3.shape[1] != 3:
        raise ValueError(f"nodes must have shape (N, 3), got {x_n3.shape}")
    if x_n3.shape[0] < 2:
        raise ValueError(f"a rope needs at least 2 nodes, got {x_n3.shape[0]}")
    if not np.all(np.isfinite(x_n3)):
        raise ValueError("rope nodes contain NaN or inf")
    return x_n3


@functools.lru_cache(maxsize=16)
def _jitter_pattern(n: int, seed: int = 0) -> FloatArray:
    pattern_n2 = np.random.default_rng([20150526, seed]).uniform(-1.0, 1.0, size=(n, 2))
    pattern_n2.flags.writeable = False
    return pattern_n2


@dataclass(frozen=True)
class _Projection:
    """The rope on the table plane: nodes ``xy_g2`` (centred, merged, jittered), the original
    segment ``segment_s`` behind each projected segment and its end heights ``z0_s``, ``z1_s``."""

    xy_g2: FloatArray
    segment_s: IntArray
    z0_s: FloatArray
    z1_s: FloatArray
    scale: float  # the rope's projected extent (1 if it has none)


def _projected(x_n3: FloatArray, *, jitter_rel: float = _JITTER_ATTEMPTS[0][0], seed: int = 0) -> _Projection:
    xy_n2 = x_n3[:, :2] - x_n3[:, :2].mean(axis=0)  # centring keeps the jitter above rounding
    extent = float(np.max(np.ptp(xy_n2, axis=0)))
    scale = extent if extent > 0.0 else 1.0
    # Merge runs of nodes that coincide in projection (a vertical piece projects to a point): the
    # segment entering a run ends at its first node's height, the one leaving starts at its last's.
    step_n = np.hypot(*np.diff(xy_n2, axis=0).T)
    first_g = np.flatnonzero(np.concatenate([[True], step_n > _MERGE_REL * scale]))
    last_g = np.concatenate([first_g[1:] - 1, [len(xy_n2) - 1]])
    xy_g2 = xy_n2[first_g] + (jitter_rel * scale) * _jitter_pattern(len(first_g), seed)
    z_n = x_n3[:, 2]
    return _Projection(xy_g2, last_g[:-1].astype(np.intp), z_n[last_g[:-1]], z_n[first_g[1:]], scale)


def _orient(e_m2: FloatArray, a_m2: FloatArray, p_k2: FloatArray) -> FloatArray:
    """(M, K) cross(e_m, p_k - a_m): > 0 when p_k lies left of the directed line a_m + t e_m.

    Every orientation value is computed by this exact expression, so values shared by two tests
    (a node common to two segments) are bit-identical and the tests agree.
    """
    return e_m2[:, None, 0] * (p_k2[None, :, 1] - a_m2[:, None, 1]) - e_m2[:, None, 1] * (
        p_k2[None, :, 0] - a_m2[:, None, 0]
    )


def _orient_pairs(e_c2: FloatArray, a_c2: FloatArray, p_c2: FloatArray) -> FloatArray:
    """Elementwise version of :func:`_orient` (same floating-point operations)."""
    return e_c2[:, 0] * (p_c2[:, 1] - a_c2[:, 1]) - e_c2[:, 1] * (p_c2[:, 0] - a_c2[:, 0])


def _straddles(d_mk: FloatArray) -> npt.NDArray[np.bool_]:
    """(M, K-1): consecutive points k, k+1 lie on different sides (zero counts as left)."""
    side = d_mk >= 0.0
    return side[:, :-1] != side[:, 1:]


def _rope_pairs(xy_n2: FloatArray, row_chunk: int = _ROW_CHUNK) -> tuple[IntArray, IntArray]:
    """Index pairs (i, j), j >= i + 2, of properly crossing segments, sorted by (i, j)."""
    n_seg = len(xy_n2) - 1
    if n_seg < 3:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    a_s2 = xy_n2[:-1]
    e_s2 = xy_n2[1:] - a_s2
    if n_seg <= row_chunk:
        x_ss = _straddles(_orient(e_s2, a_s2, xy_n2))  # [m, k]: segment k straddles line m
        i_c, j_c = np.nonzero(np.triu(x_ss & x_ss.T, 2))
        return i_c.astype(np.intp), j_c.astype(np.intp)
    i_parts, j_parts = [], []
    for m0 in range(0, n_seg, row_chunk):
        m1 = min(n_seg, m0 + row_chunk)
        x_rows = _straddles(_orient(e_s2[m0:m1], a_s2[m0:m1], xy_n2))  # (C, S)
        x_cols = _straddles(_orient(e_s2, a_s2, xy_n2[m0 : m1 + 1]))  # (S, C): seg m vs line k
        i_c, j_c = np.nonzero(x_rows & x_cols.T)
        i_c += m0
        keep = j_c >= i_c + 2
        i_parts.append(i_c[keep])
        j_parts.append(j_c[keep])
    return np.concatenate(i_parts).astype(np.intp), np.concatenate(j_parts).astype(np.intp)


@dataclass(frozen=True)
class _RopeCrossings:
    i_c: IntArray
    j_c: IntArray
    s_i_c: FloatArray
    s_j_c: FloatArray
    i_over_c: npt.NDArray[np.bool_]
    sign_c: IntArray


def _fraction(d0: FloatArray, d1: FloatArray) -> FloatArray:
    # d0 and d1 have different sides (one >= 0, the other < 0), so d0 - d1 != 0.
    return np.clip(d0 / (d0 - d1), 0.0, 1.0)


def _rope_crossings(proj: _Projection) -> _RopeCrossings:
    """Crossings between projected segments (indices into ``proj``, not the original rope)."""
    xy_n2 = proj.xy_g2
    i_c, j_c = _rope_pairs(xy_n2)
    a_s2 = xy_n2[:-1]
    e_s2 = xy_n2[1:] - a_s2
    s_j = _fraction(
        _orient_pairs(e_s2[i_c], a_s2[i_c], xy_n2[j_c]), _orient_pairs(e_s2[i_c], a_s2[i_c], xy_n2[j_c + 1])
    )
    s_i = _fraction(
        _orient_pairs(e_s2[j_c], a_s2[j_c], xy_n2[i_c]), _orient_pairs(e_s2[j_c], a_s2[j_c], xy_n2[i_c + 1])
    )
    z_i = proj.z0_s[i_c] + s_i * (proj.z1_s[i_c] - proj.z0_s[i_c])
    z_j = proj.z0_s[j_c] + s_j * (proj.z1_s[j_c] - proj.z0_s[j_c])
    i_over = z_i > z_j  # tie: the later segment is over
    cross_ij = e_s2[i_c, 0] * e_s2[j_c, 1] - e_s2[i_c, 1] * e_s2[j_c, 0]
    sign = np.where((cross_ij >= 0.0) == i_over, 1, -1).astype(np.intp)
    return _RopeCrossings(i_c, j_c, s_i, s_j, i_over, sign)


@dataclass(frozen=True)
class _ClosureCrossings:
    """Crossings of the closing arc (always over) with rope segments ``s_c``.

    ``piece_c``: index of the closing piece in traversal order (from the last node to the first),
    ``u_c``: fraction along that piece, ``v_c``: fraction along the rope segment.
    """

    s_c: IntArray
    v_c: FloatArray
    piece_c: IntArray
    u_c: FloatArray
    sign_c: IntArray


@dataclass(frozen=True)
class _Queries:
    """Query segments ``qa_q2 -> qb_q2`` against the rope; ``hit_qs``: proper crossings."""

    qa_q2: FloatArray
    qb_q2: FloatArray
    o_qn: FloatArray  # rope nodes relative to the query lines
    ca_qs: FloatArray  # query starts relative to the rope segment lines
    cb_qs: FloatArray  # query ends relative to the rope segment lines
    hit_qs: npt.NDArray[np.bool_]


def _query(xy_n2: FloatArray, qa_q2: FloatArray, qb_q2: FloatArray) -> _Queries:
    a_s2 = xy_n2[:-1]
    e_s2 = xy_n2[1:] - a_s2
    o_qn = _orient(qb_q2 - qa_q2, qa_q2, xy_n2)
    ca_qs = _orient(e_s2, a_s2, qa_q2).T
    cb_qs = _orient(e_s2, a_s2, qb_q2).T
    hit_qs = _straddles(o_qn) & ((ca_qs >= 0.0) != (cb_qs >= 0.0))
    return _Queries(qa_q2, qb_q2, o_qn, ca_qs, cb_qs, hit_qs)


def _closure_crossings(xy_n2: FloatArray, scale: float) -> _ClosureCrossings:
    """Pick a closing arc with few crossings and return them.

    Candidates, each oriented along the traversal from the last node to the first: the straight
    segment end -> start (taken whenever it crosses nothing), else the cheapest pair of rays
    end -> end + L d_k and start + L d_k -> start. The two rays are parallel, so they never cross
    each other, and L puts the segment joining their far ends beyond every node along d_k, so that
    piece crosses nothing. A piece cannot properly cross the rope segment it shares a node with.
    """
    n_seg = len(xy_n2) - 1
    if n_seg < 2:
        empty_i, empty_f = np.zeros(0, dtype=np.intp), np.zeros(0)
        return _ClosureCrossings(empty_i, empty_f, empty_i, empty_f, empty_i)
    p_end, p_start = xy_n2[-1], xy_n2[0]
    best = _query(xy_n2, p_end[None], p_start[None])
    best.hit_qs[0, [0, n_seg - 1]] = False
    if best.hit_qs.any():
        proj_nk = xy_n2 @ _DIRECTIONS_K2.T
        length_k = proj_nk.max(axis=0) - np.minimum(proj_nk[-1], proj_nk[0]) + 0.25 * scale
        qa_q2 = np.empty((2 * _N_DIRECTIONS, 2))
        qb_q2 = np.empty_like(qa_q2)
        qa_q2[0::2], qb_q2[0::2] = p_end, p_end + length_k[:, None] * _DIRECTIONS_K2
        qa_q2[1::2], qb_q2[1::2] = p_start + length_k[:, None] * _DIRECTIONS_K2, p_start
        rays = _query(xy_n2, qa_q2, qb_q2)
        rays.hit_qs[0::2, n_seg - 1] = False
        rays.hit_qs[1::2, 0] = False
        count_q = rays.hit_qs.sum(axis=1)
        cost_k = count_q[0::2] + count_q[1::2]
        gap_2 = p_start - p_end
        separation_k = np.abs(_DIRECTIONS_K2[:, 0] * gap_2[1] - _DIRECTIONS_K2[:, 1] * gap_2[0])
        cost_k[separation_k <= _RAY_MIN_SEPARATION_REL * scale] = np.iinfo(cost_k.dtype).max
        k = int(np.argmin(cost_k))
        if cost_k[k] < best.hit_qs.sum():
            pick = slice(2 * k, 2 * k + 2)
            best = _Queries(
                rays.qa_q2[pick], rays.qb_q2[pick], rays.o_qn[pick], rays.ca_qs[pick],
                rays.cb_qs[pick], rays.hit_qs[pick],
            )  # fmt: skip
    e_s2 = xy_n2[1:] - xy_n2[:-1]
    piece_c, s_c = np.nonzero(best.hit_qs)  # sorted by piece: the traversal order
    qe_c2 = best.qb_q2[piece_c] - best.qa_q2[piece_c]
    cross_c = qe_c2[:, 0] * e_s2[s_c, 1] - qe_c2[:, 1] * e_s2[s_c, 0]  # over x under
    return _ClosureCrossings(
        s_c=s_c.astype(np.intp),
        v_c=_fraction(best.o_qn[piece_c, s_c], best.o_qn[piece_c, s_c + 1]),
        piece_c=piece_c.astype(np.intp),
        u_c=_fraction(best.ca_qs[piece_c, s_c], best.cb_qs[piece_c, s_c]),
        sign_c=np.where(cross_c >= 0.0, 1, -1).astype(np.intp),
    )


# ----------------------------------------------------------------------------------------------
# Combinatorics: Gauss code, Reidemeister simplification, Alexander polynomial


def _closed_gauss_code(
    rc: _RopeCrossings, closure: _ClosureCrossings, *, n_segments: int
) -> tuple[list[Pass], list[int]]:
    """Passes along the closed curve (rope from node 0, then the closing arc) and crossing signs."""
    n_rope, n_closure = len(rc.i_c), len(closure.s_c)
    closure_ids = np.arange(n_rope, n_rope + n_closure)
    rope_ids = np.arange(n_rope)
    # First passes of all crossings, then their second passes in the same crossing order.
    seg = np.concatenate([rc.i_c, closure.s_c, rc.j_c, n_segments + closure.piece_c])
    param = np.concatenate([rc.s_i_c, closure.v_c, rc.s_j_c, closure.u_c])
    cid = np.concatenate([rope_ids, closure_ids, rope_ids, closure_ids])
    over = np.concatenate([rc.i_over_c, np.zeros(n_closure, bool), ~rc.i_over_c, np.ones(n_closure, bool)])
    order = np.lexsort((param, seg))
    # Gauss's parity condition: the two passes of a crossing of a planar curve are an odd number
    # of places apart. A violation means rounding broke the diagram (degenerate input).
    position = np.empty_like(order)
    position[order] = np.arange(len(order))
    if np.any((position[: len(cid) // 2] - position[len(cid) // 2 :]) % 2 == 0):
        raise _InconsistentDiagram("crossing passes violate Gauss's parity condition")
    seq = list(zip(cid[order].tolist(), over[order].tolist(), strict=True))
    return seq, rc.sign_c.tolist() + closure.sign_c.tolist()


def _simplify(seq: list[Pass], *, cyclic: bool) -> list[Pass]:
    """Remove Reidemeister I kinks and Reidemeister II overlays until none is left.

    R I: the two passes of a crossing are neighbours (a loop crossed by nothing). R II: two
    crossings whose passes are neighbours twice, over-over along one strand and under-under along
    the other. Both are read off the Gauss code alone; for a diagram in the plane (sphere) the
    R II pattern is either an empty bigon or a pair of nugatory crossings, removable either way.
    """
    while True:
        stack: list[Pass] = []
        for item in seq:
            if stack and stack[-1][0] == item[0]:
                stack.pop()
            else:
                stack.append(item)
        if cyclic:
            head = 0
            while len(stack) - head >= 2 and stack[head][0] == stack[-1][0]:
                stack.pop()
                head += 1
            stack = stack[head:]
        seq = stack
        size = len(seq)
        if size < 4:
            return seq
        where: dict[int, list[int]] = {}
        for p, (c, _) in enumerate(seq):
            where.setdefault(c, []).append(p)
        pair: tuple[int, int] | None = None
        for p in range(size if cyclic else size - 1):
            (a, a_over), (b, b_over) = seq[p], seq[(p + 1) % size]
            if not (a_over and b_over):
                continue
            qa = where[a][1] if where[a][0] == p else where[a][0]
            qb = where[b][1] if where[b][0] == (p + 1) % size else where[b][0]
            adjacent = (qa - qb) % size in (1, size - 1) if cyclic else abs(qa - qb) == 1
            if a != b and adjacent:
                pair = (a, b)
                break
        if pair is None:
            return seq
        seq = [item for item in seq if item[0] not in pair]


def _relabel(seq: list[Pass], signs: list[int]) -> tuple[int, list[int], list[int]]:
    """Number the crossings 1..n by first appearance: (n, signed Gauss code, signs by label)."""
    label: dict[int, int] = {}
    gauss = []
    sign_by_label = []
    for c, is_over in seq:
        if c not in label:
            label[c] = len(label) + 1
            sign_by_label.append(signs[c])
        gauss.append(label[c] if is_over else -label[c])
    return len(label), gauss, sign_by_label


def _alexander(gauss: list[int], sign_by_label: list[int]) -> tuple[int, ...]:
    """Normalised Alexander polynomial of the closed diagram with this signed Gauss code.

    Arcs run from one under-pass to the next. A crossing with over arc k, incoming under arc i and
    outgoing under arc j gives the Fox-calculus row (1 - t, t, -1) at columns (k, i, j) if
    positive and (t - 1, 1, -t) (the negative row times t) if negative.
    """
    n = len(sign_by_label)
    if n == 0:
        return UNKNOT_ALEXANDER
    start = next(p for p, g in enumerate(gauss) if g < 0) + 1
    over_arc = [0] * n
    in_arc = [0] * n
    out_arc = [0] * n
    arc = 0
    for p in range(start, start + len(gauss)):
        g = gauss[p % len(gauss)]
        if g > 0:
            over_arc[g - 1] = arc
        else:
            in_arc[-g - 1] = arc
            arc += 1
            out_arc[-g - 1] = arc % n
    big_t = 1 << (2 * n)  # > 2 * 4^(n-1) >= 2 * max |coefficient| of the minor
    rows = [[0] * (n - 1) for _ in range(n - 1)]
    for c in range(n - 1):  # drop the last crossing's row and the last arc's column
        if sign_by_label[c] > 0:
            entries = ((over_arc[c], 1 - big_t), (in_arc[c], big_t), (out_arc[c], -1))
        else:
            entries = ((over_arc[c], big_t - 1), (in_arc[c], 1), (out_arc[c], -big_t))
        for col, value in entries:
            if col < n - 1:
                rows[c][col] += value
    value = _bareiss_det(rows)
    coeffs = []
    half = big_t >> 1
    while value:
        digit = value % big_t
        if digit >= half:
            digit -= big_t
        coeffs.append(digit)
        value = (value - digit) // big_t
    while coeffs and coeffs[0] == 0:
        coeffs.pop(0)
    if not coeffs or abs(sum(coeffs)) != 1 or coeffs != coeffs[::-1]:
        raise _InconsistentDiagram(f"invalid Alexander polynomial {coeffs} for Gauss code {gauss}")
    if coeffs[-1] < 0:
        coeffs = [-c for c in coeffs]
    return tuple(coeffs)


def _bareiss_det(rows: list[list[int]]) -> int:
    """Exact determinant of a square integer matrix (fraction-free Bareiss elimination)."""
    n = len(rows)
    if n == 0:
        return 1
    a = [row[:] for row in rows]
    sign = 1
    prev = 1
    for k in range(n - 1):
        if a[k][k] == 0:
            for r in range(k + 1, n):
                if a[r][k] != 0:
                    a[k], a[r] = a[r], a[k]
                    sign = -sign
                    break
            else:
                return 0
        pivot = a[k][k]
        row_k = a[k]
        for i in range(k + 1, n):
            row_i = a[i]
            factor = row_i[k]
            for j in range(k + 1, n):
                row_i[j] = (row_i[j] * pivot - factor * row_k[j]) // prev
        prev = pivot
    return sign * a[n - 1][n - 1]
