"""Tests for core.knots.layout: curls and overlays of a few links are dropped, loops and clasps stay.

Ropes are polylines drawn on a grid (one unit per link, heights set per strand), so which crossings
exist and which strand is over is known from the drawing.
"""

from __future__ import annotations

import numpy as np

from core.knots import find_crossings
from core.knots.layout import layout_crossings


def _polyline(*points: tuple[float, float, float]) -> np.ndarray:
    """Nodes along the straight pieces between ``points``, about one unit apart."""
    out = [np.array(points[0], float)]
    for a, b in zip(points, points[1:], strict=False):
        a_3, b_3 = np.array(a, float), np.array(b, float)
        k = max(int(np.ceil(np.linalg.norm(b_3[:2] - a_3[:2]))), 1)
        out += [a_3 + (b_3 - a_3) * t for t in np.arange(1, k + 1) / k]
    return np.array(out)


def _two_passes(*, z_first: float, z_second: float, far: bool = False) -> np.ndarray:
    """A straight strand along y = 0 (z = 0), then the rope turns back and crosses it at x = 11 (height
    ``z_first``) and at x = 8 (or x = 1 if ``far``; height ``z_second``) on its way home."""
    x2 = 1.0 if far else 8.0
    return _polyline((0, 0, 0), (20, 0, 0), (20, 3, 0), (11, 3, z_first), (11, -2, z_first), (x2, -2, z_second),
                     (x2, 3, z_second), (0, 6, z_second))


def test_a_curl_of_a_few_links_is_dropped_and_a_long_loop_is_kept() -> None:
    # along x, a curl of about 6 links at x = 11.5, then on along y = -1
    curl = _polyline((0, 0, 0), (13, 0, 0), (13, 1, 0), (11.5, 1, 1), (11.5, -1, 1), (25, -1, 1))
    assert len(find_crossings(curl)) == 1
    assert layout_crossings(curl) == []
    assert len(layout_crossings(curl, max_links=3)) == 1  # the curl is longer than 3 links
    # the same shape stretched to a loop of 30+ links is the layout
    loop = _polyline((0, 0, 0), (20, 0, 0), (20, 8, 0), (11.5, 8, 1), (11.5, -4, 1), (30, -4, 1))
    assert len(layout_crossings(loop)) == 1


def test_an_overlay_is_dropped_and_a_clasp_is_kept() -> None:
    overlay = _two_passes(z_first=1.0, z_second=1.0)  # over the strand twice, 3 links apart on it
    assert len(find_crossings(overlay)) == 2
    assert layout_crossings(overlay) == []
    clasp = _two_passes(z_first=1.0, z_second=-1.0)  # over, then under: a wrap, not removable
    assert len(layout_crossings(clasp)) == 2
    wide = _two_passes(z_first=1.0, z_second=1.0, far=True)  # 10 links apart on the straight strand
    assert len(layout_crossings(wide)) == 2


def test_kept_crossings_are_the_found_ones() -> None:
    # the curl, then back over its own tail (x = 15) and over the first strand (x = 5), far apart
    rope = _polyline((0, 0, 0), (13, 0, 0), (13, 1, 0), (11.5, 1, 1), (11.5, -1, 1), (20, -1, 1), (20, 3, 1),
                     (15, 3, 2), (15, -4, 2), (5, -4, 2), (5, 2, 2))
    found, kept = find_crossings(rope), layout_crossings(rope)
    assert len(found) == 3 and len(kept) == 2
    assert all(c in found for c in kept)
    assert all(c.over == c.j for c in kept)  # the last strand passes over both
