"""The crossings that make a rope's layout: its diagram without small curls and overlays.

Index letters: c = crossing, p = pass (one of a crossing's two passages along the rope).

A rope laid down by a gripper often carries a curl a few links long (an end flipped over itself, a
fold where a tented strand was laid back) or runs along another strand for a few links, crossing it
two or three times. Neither changes which strand lies where, but both change the crossings a
scripted step reads. ``layout_crossings`` removes, until none is left:

- (I) a crossing whose two passes are neighbours along the rope and at most ``max_links`` links
  apart: a curl that nothing passes through;
- (II) two crossings whose passes are neighbours along both strands, the same strand over both, and
  at most ``max_links`` links apart on each strand: an overlay.

These are the classifier's Reidemeister moves (``core.knots.alexander.simplify``) restricted to
short arcs. Large loops stay: on an open rope every loop is a removable kink for the knot type, but
a loop is exactly what a step that threads the end through it must see.
"""

from __future__ import annotations

import numpy.typing as npt

from core.knots.crossings import Crossing, find_crossings

SMALL_LINKS = 8  # default ``max_links``: the figure-eight's loops are 25+ links, its curls 2-6


def layout_crossings(nodes_n3: npt.ArrayLike, *, max_links: int = SMALL_LINKS) -> list[Crossing]:
    """The rope's crossings (``find_crossings``) without curls and overlays of at most
    ``max_links`` links, in ``find_crossings`` order."""
    crossings = find_crossings(nodes_n3)
    # passes along the rope: (position in links from node 0, crossing index, is over)
    passes_p = sorted((pos, c, over) for c, x in enumerate(crossings)
                      for pos, over in ((x.i + x.s_i, x.over == x.i), (x.j + x.s_j, x.over == x.j)))
    kept = set(range(len(crossings)))
    while True:
        passes_p = [q for q in passes_p if q[1] in kept]
        removed = _curl(passes_p, max_links) or _overlay(passes_p, max_links)
        if not removed:
            return [x for c, x in enumerate(crossings) if c in kept]
        kept -= removed


def _curl(passes_p: list[tuple[float, int, bool]], max_links: int) -> set[int]:
    for (pos_a, a, _), (pos_b, b, _) in zip(passes_p, passes_p[1:], strict=False):
        if a == b and pos_b - pos_a <= max_links:
            return {a}
    return set()


def _overlay(passes_p: list[tuple[float, int, bool]], max_links: int) -> set[int]:
    where: dict[int, list[int]] = {}
    for p, (_, c, _) in enumerate(passes_p):
        where.setdefault(c, []).append(p)
    for p in range(len(passes_p) - 1):
        (pos_a, a, a_over), (pos_b, b, b_over) = passes_p[p], passes_p[p + 1]
        if a == b or not (a_over and b_over) or pos_b - pos_a > max_links:
            continue
        qa = where[a][1] if where[a][0] == p else where[a][0]
        qb = where[b][1] if where[b][0] == p + 1 else where[b][0]
        if abs(qa - qb) == 1 and abs(passes_p[qa][0] - passes_p[qb][0]) <= max_links:
            return {a, b}
    return set()


__all__ = ["SMALL_LINKS", "layout_crossings"]
