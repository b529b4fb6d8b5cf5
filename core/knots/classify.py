"""Knot classification of a rope closed over (or under) everything (``core.knots`` describes the
method)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from core.knots.alexander import (
    FIGURE_EIGHT_ALEXANDER,
    TREFOIL_ALEXANDER,
    UNKNOT_ALEXANDER,
    InconsistentDiagram,
    Pass,
    alexander,
    closed_gauss_code,
    relabel,
    simplify,
)
from core.knots.closure import closure_crossings
from core.knots.crossings import JITTER_ATTEMPTS, Projection, projected, rope_crossings, validated

KnotType = Literal["unknot", "overhand", "figure_eight", "other"]
# Where the closing arc runs: "over" (up from the last node, above everything, down to the first)
# or "under" (the same arc in projection, below everything). A rope whose knot needs one particular
# closure (a tail lying in a loop, a tangle) is knotted under one and not under the other; a tied
# knot with free ends is the same knot under both.
Closure = Literal["over", "under"]
CLOSURES: tuple[Closure, ...] = ("over", "under")

_KNOT_TYPES: dict[tuple[int, ...], KnotType] = {
    UNKNOT_ALEXANDER: "unknot",
    TREFOIL_ALEXANDER: "overhand",
    FIGURE_EIGHT_ALEXANDER: "figure_eight",
}


@dataclass(frozen=True)
class KnotAnalysis:
    """Knot classification of a rope closed over the top (``closure="over"``) or under everything.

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
    closure: Closure = "over"


# ----------------------------------------------------------------------------------------------
# Public API


def analyze(nodes_n3: npt.ArrayLike, *, closure: Closure = "over") -> KnotAnalysis:
    """Classify the knot of the rope ``nodes_n3`` (N, 3), closed by an arc above everything
    (``closure="over"``) or below everything (``"under"``)."""
    if closure not in CLOSURES:
        raise ValueError(f"closure must be one of {CLOSURES}, got {closure!r}")
    x_n3 = validated(nodes_n3)
    for jitter_rel, seed in JITTER_ATTEMPTS:
        try:
            return _analyze(projected(x_n3, jitter_rel=jitter_rel, seed=seed), closure=closure)
        except InconsistentDiagram:
            continue
    raise RuntimeError("rope too degenerate to classify: crossing diagram inconsistent after all jitters")


def _analyze(proj: Projection, *, closure: Closure = "over") -> KnotAnalysis:
    rc = rope_crossings(proj)
    n_rope = len(rc.i_c)
    arc = closure_crossings(proj.xy_g2, proj.scale)
    n_closure = len(arc.s_c)
    seq: list[Pass] = []
    signs: list[int] = []
    if n_rope + n_closure > 0:
        seq, signs = closed_gauss_code(rc, arc, n_segments=len(proj.xy_g2) - 1, closure_over=closure == "over")
        seq = simplify(seq, cyclic=True)
    labels, gauss, sign_by_label = relabel(seq, signs)
    polynomial = alexander(gauss, sign_by_label)
    determinant = abs(sum(c * (-1) ** p for p, c in enumerate(polynomial)))
    return KnotAnalysis(
        knot_type=_KNOT_TYPES.get(polynomial, "other"),
        n_crossings=n_rope,
        n_closure_crossings=n_closure,
        reduced_crossings=labels,
        alexander=polynomial,
        determinant=determinant,
        gauss_code=tuple(gauss),
        crossing_signs=tuple(sign_by_label),
        closure=closure,
    )


def knot_type(nodes_n3: npt.ArrayLike, *, closure: Closure = "over") -> KnotType:
    """Knot type of the rope closed over the top (or under everything): "unknot", "overhand",
    "figure_eight" or "other"."""
    return analyze(nodes_n3, closure=closure).knot_type


def matches_overhand_pattern(nodes_n3: npt.ArrayLike) -> bool:
    """The original system's crossing-pattern test, kept as a cross-check.

    Along the open rope (no closure), after removing Reidemeister I twists and II overlays, an
    overhand knot shows exactly 6 passes, alternating over/under, with crossing k met again at
    pass k + 3. It misses knots whose tails cross the core (use :func:`knot_type`).
    """
    rc = rope_crossings(projected(validated(nodes_n3)))
    seg = np.concatenate([rc.i_c, rc.j_c])
    param = np.concatenate([rc.s_i_c, rc.s_j_c])
    cid = np.concatenate([np.arange(len(rc.i_c))] * 2)
    over = np.concatenate([rc.i_over_c, ~rc.i_over_c])
    order = np.lexsort((param, seg))
    seq = simplify(list(zip(cid[order].tolist(), over[order].tolist(), strict=True)), cyclic=False)
    if len(seq) != 6:
        return False
    alternating = all(seq[p][1] != seq[p + 1][1] for p in range(5))
    return alternating and all(seq[p][0] == seq[p + 3][0] for p in range(3))


# ----------------------------------------------------------------------------------------------
# Geometry
