"""Crossings and knot classification of a rope given as a polyline of node positions.

Index letters: n = rope node, g = node of the projected polyline (consecutive nodes that coincide
on the table plane are merged), s = segment (from node s to node s + 1), c = crossing, q = query
segment (pieces of candidate closing arcs), k = candidate closing direction.

Method (docs/design.md §4):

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
   ``closure="under"`` closes with the same arc in projection passing *under* everything (down from
   the last node, below everything, up to the first): the arc's passes swap over/under and its
   crossings' signs flip. A knot tied in a rope with free ends is the same knot under both; a
   "knot" that exists only through one closure (a tail lying inside a loop, a tangle) is not.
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

Modules: ``crossings`` (projection and rope crossings), ``closure`` (the closing arc), ``alexander``
(Gauss code, simplification, Alexander polynomial), ``classify`` (the knot type), ``layout`` (the
crossings without curls and overlays of a few links, which scripted steps read).
"""

from core.knots.alexander import FIGURE_EIGHT_ALEXANDER, TREFOIL_ALEXANDER, UNKNOT_ALEXANDER
from core.knots.classify import CLOSURES, Closure, KnotAnalysis, KnotType, analyze, knot_type, matches_overhand_pattern
from core.knots.crossings import Crossing, crossing_count, find_crossings

__all__ = [
    "CLOSURES",
    "FIGURE_EIGHT_ALEXANDER",
    "TREFOIL_ALEXANDER",
    "UNKNOT_ALEXANDER",
    "Closure",
    "Crossing",
    "KnotAnalysis",
    "KnotType",
    "analyze",
    "crossing_count",
    "find_crossings",
    "knot_type",
    "matches_overhand_pattern",
]
