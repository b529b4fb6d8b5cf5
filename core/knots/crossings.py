"""Crossings of a rope with itself, seen from above (projection along world z).

Index letters: n = rope node, g = node of the projected polyline (consecutive nodes that coincide
on the table plane are merged), s = segment (from node s to node s + 1), c = crossing.
Method: ``core.knots`` (steps 1 and 2).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

# Jitter of the projection, as a fraction of the rope's extent, and its seed. Later entries are
# fallbacks for numerically degenerate input (e.g. several non-consecutive nodes on one point),
# used only when the diagram found with the previous one is inconsistent.
JITTER_ATTEMPTS = ((1e-9, 0), (1e-6, 1), (1e-4, 2), (1e-3, 3))
MERGE_REL = 1e-7  # consecutive nodes closer than this (of the extent) on the table are merged
ROW_CHUNK = 512  # segments per block in the all-pairs test (bounds memory for very long ropes)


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


def find_crossings(nodes_n3: npt.ArrayLike) -> list[Crossing]:
    """Crossings of the rope with itself in projection along z, ordered by (i, j).

    Segments of zero length on the table (duplicate nodes, vertical pieces) never cross anything;
    the crossing is reported on the real segment next to them.
    """
    x_n3 = validated(nodes_n3)
    proj = projected(x_n3)
    rc = rope_crossings(proj)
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
    return len(rope_pairs(projected(validated(nodes_n3)).xy_g2)[0])


def validated(nodes_n3: npt.ArrayLike) -> FloatArray:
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
def jitter_pattern(n: int, seed: int = 0) -> FloatArray:
    pattern_n2 = np.random.default_rng([20150526, seed]).uniform(-1.0, 1.0, size=(n, 2))
    pattern_n2.flags.writeable = False
    return pattern_n2


@dataclass(frozen=True)
class Projection:
    """The rope on the table plane: nodes ``xy_g2`` (centred, merged, jittered), the original
    segment ``segment_s`` behind each projected segment and its end heights ``z0_s``, ``z1_s``."""

    xy_g2: FloatArray
    segment_s: IntArray
    z0_s: FloatArray
    z1_s: FloatArray
    scale: float  # the rope's projected extent (1 if it has none)


def projected(x_n3: FloatArray, *, jitter_rel: float = JITTER_ATTEMPTS[0][0], seed: int = 0) -> Projection:
    xy_n2 = x_n3[:, :2] - x_n3[:, :2].mean(axis=0)  # centring keeps the jitter above rounding
    extent = float(np.max(np.ptp(xy_n2, axis=0)))
    scale = extent if extent > 0.0 else 1.0
    # Merge runs of nodes that coincide in projection (a vertical piece projects to a point): the
    # segment entering a run ends at its first node's height, the one leaving starts at its last's.
    step_n = np.hypot(*np.diff(xy_n2, axis=0).T)
    first_g = np.flatnonzero(np.concatenate([[True], step_n > MERGE_REL * scale]))
    last_g = np.concatenate([first_g[1:] - 1, [len(xy_n2) - 1]])
    xy_g2 = xy_n2[first_g] + (jitter_rel * scale) * jitter_pattern(len(first_g), seed)
    z_n = x_n3[:, 2]
    return Projection(xy_g2, last_g[:-1].astype(np.intp), z_n[last_g[:-1]], z_n[first_g[1:]], scale)


def orient(e_m2: FloatArray, a_m2: FloatArray, p_k2: FloatArray) -> FloatArray:
    """(M, K) cross(e_m, p_k - a_m): > 0 when p_k lies left of the directed line a_m + t e_m.

    Every orientation value is computed by this exact expression, so values shared by two tests
    (a node common to two segments) are bit-identical and the tests agree.
    """
    return e_m2[:, None, 0] * (p_k2[None, :, 1] - a_m2[:, None, 1]) - e_m2[:, None, 1] * (
        p_k2[None, :, 0] - a_m2[:, None, 0]
    )


def orient_pairs(e_c2: FloatArray, a_c2: FloatArray, p_c2: FloatArray) -> FloatArray:
    """Elementwise version of :func:`orient` (same floating-point operations)."""
    return e_c2[:, 0] * (p_c2[:, 1] - a_c2[:, 1]) - e_c2[:, 1] * (p_c2[:, 0] - a_c2[:, 0])


def straddles(d_mk: FloatArray) -> npt.NDArray[np.bool_]:
    """(M, K-1): consecutive points k, k+1 lie on different sides (zero counts as left)."""
    side = d_mk >= 0.0
    return side[:, :-1] != side[:, 1:]


def rope_pairs(xy_n2: FloatArray, row_chunk: int = ROW_CHUNK) -> tuple[IntArray, IntArray]:
    """Index pairs (i, j), j >= i + 2, of properly crossing segments, sorted by (i, j)."""
    n_seg = len(xy_n2) - 1
    if n_seg < 3:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    a_s2 = xy_n2[:-1]
    e_s2 = xy_n2[1:] - a_s2
    if n_seg <= row_chunk:
        x_ss = straddles(orient(e_s2, a_s2, xy_n2))  # [m, k]: segment k straddles line m
        i_c, j_c = np.nonzero(np.triu(x_ss & x_ss.T, 2))
        return i_c.astype(np.intp), j_c.astype(np.intp)
    i_parts, j_parts = [], []
    for m0 in range(0, n_seg, row_chunk):
        m1 = min(n_seg, m0 + row_chunk)
        x_rows = straddles(orient(e_s2[m0:m1], a_s2[m0:m1], xy_n2))  # (C, S)
        x_cols = straddles(orient(e_s2, a_s2, xy_n2[m0 : m1 + 1]))  # (S, C): seg m vs line k
        i_c, j_c = np.nonzero(x_rows & x_cols.T)
        i_c += m0
        keep = j_c >= i_c + 2
        i_parts.append(i_c[keep])
        j_parts.append(j_c[keep])
    return np.concatenate(i_parts).astype(np.intp), np.concatenate(j_parts).astype(np.intp)


@dataclass(frozen=True)
class RopeCrossings:
    i_c: IntArray
    j_c: IntArray
    s_i_c: FloatArray
    s_j_c: FloatArray
    i_over_c: npt.NDArray[np.bool_]
    sign_c: IntArray


def fraction(d0: FloatArray, d1: FloatArray) -> FloatArray:
    # d0 and d1 have different sides (one >= 0, the other < 0), so d0 - d1 != 0.
    return np.clip(d0 / (d0 - d1), 0.0, 1.0)


def rope_crossings(proj: Projection) -> RopeCrossings:
    """Crossings between projected segments (indices into ``proj``, not the original rope)."""
    xy_n2 = proj.xy_g2
    i_c, j_c = rope_pairs(xy_n2)
    a_s2 = xy_n2[:-1]
    e_s2 = xy_n2[1:] - a_s2
    s_j = fraction(
        orient_pairs(e_s2[i_c], a_s2[i_c], xy_n2[j_c]), orient_pairs(e_s2[i_c], a_s2[i_c], xy_n2[j_c + 1])
    )
    s_i = fraction(
        orient_pairs(e_s2[j_c], a_s2[j_c], xy_n2[i_c]), orient_pairs(e_s2[j_c], a_s2[j_c], xy_n2[i_c + 1])
    )
    z_i = proj.z0_s[i_c] + s_i * (proj.z1_s[i_c] - proj.z0_s[i_c])
    z_j = proj.z0_s[j_c] + s_j * (proj.z1_s[j_c] - proj.z0_s[j_c])
    i_over = z_i > z_j  # tie: the later segment is over
    cross_ij = e_s2[i_c, 0] * e_s2[j_c, 1] - e_s2[i_c, 1] * e_s2[j_c, 0]
    sign = np.where((cross_ij >= 0.0) == i_over, 1, -1).astype(np.intp)
    return RopeCrossings(i_c, j_c, s_i, s_j, i_over, sign)
