"""The closing arc: the rope closed by an arc that passes over everything (step 3 of ``core.knots``);
the same arc in projection serves the closure under everything (``core.knots.alexander`` flips it).

Index letters: n = rope node, s = rope segment, c = crossing of the arc with the rope, q = query
segment (pieces of candidate closing arcs), k = candidate closing direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.knots.crossings import FloatArray, IntArray, fraction, orient, straddles

RAY_MIN_SEPARATION_REL = 1e-7  # parallel closing rays closer than this (of the extent): unsafe
N_DIRECTIONS = 16
ANGLES_K = 2.0 * np.pi * np.arange(N_DIRECTIONS) / N_DIRECTIONS + 0.3  # off-axis on purpose
DIRECTIONS_K2 = np.stack([np.cos(ANGLES_K), np.sin(ANGLES_K)], axis=1)


@dataclass(frozen=True)
class ClosureCrossings:
    """Crossings of the closing arc (here over; ``closed_gauss_code`` flips them for the closure under)
    with rope segments ``s_c``.

    ``piece_c``: index of the closing piece in traversal order (from the last node to the first),
    ``u_c``: fraction along that piece, ``v_c``: fraction along the rope segment.
    """

    s_c: IntArray
    v_c: FloatArray
    piece_c: IntArray
    u_c: FloatArray
    sign_c: IntArray


@dataclass(frozen=True)
class Queries:
    """Query segments ``qa_q2 -> qb_q2`` against the rope; ``hit_qs``: proper crossings."""

    qa_q2: FloatArray
    qb_q2: FloatArray
    o_qn: FloatArray  # rope nodes relative to the query lines
    ca_qs: FloatArray  # query starts relative to the rope segment lines
    cb_qs: FloatArray  # query ends relative to the rope segment lines
    hit_qs: npt.NDArray[np.bool_]


def query(xy_n2: FloatArray, qa_q2: FloatArray, qb_q2: FloatArray) -> Queries:
    a_s2 = xy_n2[:-1]
    e_s2 = xy_n2[1:] - a_s2
    o_qn = orient(qb_q2 - qa_q2, qa_q2, xy_n2)
    ca_qs = orient(e_s2, a_s2, qa_q2).T
    cb_qs = orient(e_s2, a_s2, qb_q2).T
    hit_qs = straddles(o_qn) & ((ca_qs >= 0.0) != (cb_qs >= 0.0))
    return Queries(qa_q2, qb_q2, o_qn, ca_qs, cb_qs, hit_qs)


def closure_crossings(xy_n2: FloatArray, scale: float) -> ClosureCrossings:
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
        return ClosureCrossings(empty_i, empty_f, empty_i, empty_f, empty_i)
    p_end, p_start = xy_n2[-1], xy_n2[0]
    best = query(xy_n2, p_end[None], p_start[None])
    best.hit_qs[0, [0, n_seg - 1]] = False
    if best.hit_qs.any():
        proj_nk = xy_n2 @ DIRECTIONS_K2.T
        length_k = proj_nk.max(axis=0) - np.minimum(proj_nk[-1], proj_nk[0]) + 0.25 * scale
        qa_q2 = np.empty((2 * N_DIRECTIONS, 2))
        qb_q2 = np.empty_like(qa_q2)
        qa_q2[0::2], qb_q2[0::2] = p_end, p_end + length_k[:, None] * DIRECTIONS_K2
        qa_q2[1::2], qb_q2[1::2] = p_start + length_k[:, None] * DIRECTIONS_K2, p_start
        rays = query(xy_n2, qa_q2, qb_q2)
        rays.hit_qs[0::2, n_seg - 1] = False
        rays.hit_qs[1::2, 0] = False
        count_q = rays.hit_qs.sum(axis=1)
        cost_k = count_q[0::2] + count_q[1::2]
        gap_2 = p_start - p_end
        separation_k = np.abs(DIRECTIONS_K2[:, 0] * gap_2[1] - DIRECTIONS_K2[:, 1] * gap_2[0])
        cost_k[separation_k <= RAY_MIN_SEPARATION_REL * scale] = np.iinfo(cost_k.dtype).max
        k = int(np.argmin(cost_k))
        if cost_k[k] < best.hit_qs.sum():
            pick = slice(2 * k, 2 * k + 2)
            best = Queries(
                rays.qa_q2[pick], rays.qb_q2[pick], rays.o_qn[pick], rays.ca_qs[pick],
                rays.cb_qs[pick], rays.hit_qs[pick],
            )  # fmt: skip
    e_s2 = xy_n2[1:] - xy_n2[:-1]
    piece_c, s_c = np.nonzero(best.hit_qs)  # sorted by piece: the traversal order
    qe_c2 = best.qb_q2[piece_c] - best.qa_q2[piece_c]
    cross_c = qe_c2[:, 0] * e_s2[s_c, 1] - qe_c2[:, 1] * e_s2[s_c, 0]  # over x under
    return ClosureCrossings(
        s_c=s_c.astype(np.intp),
        v_c=fraction(best.o_qn[piece_c, s_c], best.o_qn[piece_c, s_c + 1]),
        piece_c=piece_c.astype(np.intp),
        u_c=fraction(best.ca_qs[piece_c, s_c], best.cb_qs[piece_c, s_c]),
        sign_c=np.where(cross_c >= 0.0, 1, -1).astype(np.intp),
    )


# ----------------------------------------------------------------------------------------------
# Combinatorics: Gauss code, Reidemeister simplification, Alexander polynomial
