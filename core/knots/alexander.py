"""Gauss code of the closed diagram, its Reidemeister simplification and the Alexander polynomial
(step 4 of ``core.knots``)."""

from __future__ import annotations

import numpy as np

from core.knots.closure import ClosureCrossings
from core.knots.crossings import RopeCrossings

Pass = tuple[int, bool]  # one passage through a crossing: (crossing id, is over)

UNKNOT_ALEXANDER: tuple[int, ...] = (1,)
TREFOIL_ALEXANDER: tuple[int, ...] = (1, -1, 1)
FIGURE_EIGHT_ALEXANDER: tuple[int, ...] = (1, -3, 1)


class InconsistentDiagram(RuntimeError):
    """Floating-point crossing tests produced a diagram no planar curve has."""


def closed_gauss_code(
    rc: RopeCrossings, closure: ClosureCrossings, *, n_segments: int, closure_over: bool = True
) -> tuple[list[Pass], list[int]]:
    """Passes along the closed curve (rope from node 0, then the closing arc) and crossing signs.

    ``closure_over=False``: the closing arc passes *under* everything instead (the same arc in
    projection): its crossings' over/under passes swap and their signs flip.
    """
    n_rope, n_closure = len(rc.i_c), len(closure.s_c)
    closure_ids = np.arange(n_rope, n_rope + n_closure)
    rope_ids = np.arange(n_rope)
    # First passes of all crossings, then their second passes in the same crossing order.
    seg = np.concatenate([rc.i_c, closure.s_c, rc.j_c, n_segments + closure.piece_c])
    param = np.concatenate([rc.s_i_c, closure.v_c, rc.s_j_c, closure.u_c])
    cid = np.concatenate([rope_ids, closure_ids, rope_ids, closure_ids])
    arc_over = np.full(n_closure, closure_over)
    over = np.concatenate([rc.i_over_c, ~arc_over, ~rc.i_over_c, arc_over])
    order = np.lexsort((param, seg))
    # Gauss's parity condition: the two passes of a crossing of a planar curve are an odd number
    # of places apart. A violation means rounding broke the diagram (degenerate input).
    position = np.empty_like(order)
    position[order] = np.arange(len(order))
    if np.any((position[: len(cid) // 2] - position[len(cid) // 2 :]) % 2 == 0):
        raise InconsistentDiagram("crossing passes violate Gauss's parity condition")
    seq = list(zip(cid[order].tolist(), over[order].tolist(), strict=True))
    closure_signs = closure.sign_c if closure_over else -closure.sign_c
    return seq, rc.sign_c.tolist() + closure_signs.tolist()


def simplify(seq: list[Pass], *, cyclic: bool) -> list[Pass]:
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


def relabel(seq: list[Pass], signs: list[int]) -> tuple[int, list[int], list[int]]:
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


def alexander(gauss: list[int], sign_by_label: list[int]) -> tuple[int, ...]:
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
    value = bareiss_det(rows)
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
        raise InconsistentDiagram(f"invalid Alexander polynomial {coeffs} for Gauss code {gauss}")
    if coeffs[-1] < 0:
        coeffs = [-c for c in coeffs]
    return tuple(coeffs)


def bareiss_det(rows: list[list[int]]) -> int:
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
