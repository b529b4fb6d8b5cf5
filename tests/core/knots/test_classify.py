"""Tests for core.knots: crossings and knot classification of ropes closed over the top.

Index letters: n = rope node, k = sample of a curve parameter.

Ground truth comes from the construction, never from the code under test: closed parametric knot
curves (trefoil, figure-eight, torus knots) and braid closures are cut open where the cut is clear
of every other strand, and their ends get tails that either pass *over* everything they meet
(lifted tails) or cross nothing (radial tails leaving the convex hull). With the closing arc above
everything, such a rope is isotopic to the closed curve, so it is that knot. Sampled polygons are
checked to be isotopic to the smooth curves they approximate (straight-line homotopy argument).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial import ConvexHull, cKDTree

from core.knots import alexander as gauss_alexander
from core.knots import analyze, classify, crossing_count, crossings, find_crossings, knot_type, matches_overhand_pattern

TWO_PI = 2.0 * np.pi
CUT_GAP = 1e-3  # parameter gap left where a closed curve is cut open
N_CUTS = 36
NODE_COUNTS = (40, 70, 200)

# Alexander polynomials (coefficients from t^0), from the knot tables.
ALEX_TREFOIL = (1, -1, 1)
ALEX_FIGURE_EIGHT = (1, -3, 1)
ALEX_5_1 = (1, -1, 1, -1, 1)
ALEX_5_2 = (2, -3, 2)
ALEX_GRANNY = (1, -2, 3, -2, 1)  # (t^2 - t + 1)^2, also the square knot


# ----------------------------------------------------------------------------------------------
# Curves


def trefoil_unit(t: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t), -np.sin(3 * t)], -1)


def figure_eight_unit(t: np.ndarray) -> np.ndarray:
    c = 2 + np.cos(2 * t)
    return np.stack([c * np.cos(3 * t), c * np.sin(3 * t), np.sin(4 * t)], -1)


def torus_unit(p: int, q: int) -> Callable[[np.ndarray], np.ndarray]:
    def curve(t: np.ndarray) -> np.ndarray:
        r = 2 + np.cos(q * t)
        return np.stack([r * np.cos(p * t), r * np.sin(p * t), -np.sin(q * t)], -1)

    curve.__name__ = f"torus_{p}_{q}"
    return curve


TORUS_2_5 = torus_unit(2, 5)
TORUS_2_31 = torus_unit(2, 31)


@dataclass(frozen=True)
class Shape:
    """A unit curve (xy radius <= 3, |z| <= 1) scaled to ``width`` across and +-``height``."""

    unit: Callable[[np.ndarray], np.ndarray]
    width: float = 0.3
    height: float = 0.02
    mirror: bool = False

    def __call__(self, t: np.ndarray) -> np.ndarray:
        xy = self.width / 6.0
        return self.unit(np.asarray(t, dtype=float)) * [xy, xy, -self.height if self.mirror else self.height]

    @property
    def radius(self) -> float:
        return self.width / 2.0


def rigid_z(x_n3: np.ndarray, seed: int) -> np.ndarray:
    """Random rotation about z plus a random translation."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, TWO_PI)
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return x_n3 @ rot.T + rng.uniform(-1.0, 1.0, 3)


def polyline(keys: list[np.ndarray], n: int) -> np.ndarray:
    """``n`` nodes on the polyline through ``keys`` (all keys included), spread by length."""
    keys_k3 = np.asarray(keys, dtype=float)
    lengths = np.linalg.norm(np.diff(keys_k3, axis=0), axis=1) + 1e-12
    extra = n - len(keys_k3)
    assert extra >= 0
    counts = np.floor(extra * lengths / lengths.sum()).astype(int)
    counts[np.argsort(-lengths)[: extra - counts.sum()]] += 1
    out = [keys_k3[:1]]
    for p in range(len(lengths)):
        f = np.arange(1, counts[p] + 2)[:, None] / (counts[p] + 1)
        out.append(keys_k3[p] + f * (keys_k3[p + 1] - keys_k3[p]))
    nodes = np.concatenate(out)
    assert len(nodes) == n
    return nodes


# ----------------------------------------------------------------------------------------------
# Fixture checks (independent of core.knots)


def assert_faithful(shape: Shape, t_k: np.ndarray, sub: int = 12) -> None:
    """The polygon through shape(t_k) is isotopic to the smooth curve (closed over the cut gap).

    Straight-line homotopy from curve to polygon moves each point by at most eps; it stays an
    isotopy if points farther apart than a couple of samples along the curve are > 2 eps apart.
    """
    u = np.arange(sub) / sub
    tau = np.append((t_k[:-1, None] + u * np.diff(t_k)[:, None]).ravel(), t_k[-1])
    seg = np.minimum(np.arange(len(tau)) // sub, len(t_k) - 2)
    frac = (tau - t_k[seg]) / (t_k[seg + 1] - t_k[seg])
    p_k3 = shape(t_k)
    lerp = p_k3[seg] + frac[:, None] * (p_k3[seg + 1] - p_k3[seg])
    curve = shape(tau)
    eps = float(np.linalg.norm(curve - lerp, axis=1).max())
    pairs = cKDTree(curve).query_pairs(2.05 * eps, output_type="ndarray")
    dt = np.abs(tau[pairs[:, 0]] - tau[pairs[:, 1]]) % TWO_PI
    dt = np.minimum(dt, TWO_PI - dt)
    assert np.all(dt <= 2.0 * np.diff(t_k).max()), "polygon too coarse to represent the curve"


@functools.cache
def dense_xy(shape: Shape, n: int = 6000) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * TWO_PI / n
    return t, shape(t)[:, :2]


@functools.cache
def clear_cuts(shape: Shape, count: int = N_CUTS) -> tuple[float, ...]:
    """``count`` cut parameters whose projection is > 1.3 % of the width from every other strand."""
    t, xy = dense_xy(shape)
    tree = cKDTree(xy)
    clear = 0.013 * shape.width
    cuts = []
    for k in range(count):
        t0 = TWO_PI * (k + 0.5) / count
        for _ in range(60):
            near = tree.query_ball_point(shape(np.array([t0]))[0, :2], clear + 0.002 * shape.width)
            dt = np.abs(t[near] - t0) % TWO_PI
            if np.all(np.minimum(dt, TWO_PI - dt) < 0.3):
                break
            t0 += 0.011
        else:
            raise AssertionError("no clear cut found")
        cuts.append(t0)
    return tuple(cuts)


@functools.cache
def hull_window(shape: Shape) -> tuple[float, float]:
    """Parameters (t_end, t_start) bounding an arc around the farthest point that lies on the
    convex hull boundary: that arc crosses nothing, and radial rays from its ends leave the hull."""
    t, xy = dense_xy(shape)
    hull = ConvexHull(xy)
    order = {int(v): p for p, v in enumerate(hull.vertices)}
    k_far = int(np.argmax(np.linalg.norm(xy, axis=1)))
    w = 1
    while True:
        idx = [(k_far + d) % len(t) for d in range(-w - 1, w + 2)]
        if not all(i in order for i in idx):
            break
        steps = {(order[b] - order[a]) % len(order) for a, b in zip(idx[:-1], idx[1:], strict=True)}
        if not steps <= {1, len(order) - 1} or len(steps) != 1:
            break
        w += 1
    w = int(0.6 * w)
    assert w * TWO_PI / len(t) > 0.05, "hull window too small"
    return t[k_far] - w * TWO_PI / len(t), t[k_far] + w * TWO_PI / len(t)


# ----------------------------------------------------------------------------------------------
# Rope builders


def cut_core(shape: Shape, t0: float, n_core: int) -> np.ndarray:
    t_k = t0 + np.linspace(0.0, TWO_PI - CUT_GAP, n_core)
    assert_faithful(shape, t_k)
    return shape(t_k)


def lifted_tail(anchor_3: np.ndarray, dir_2: np.ndarray, *, z_top: float, reach: float, flat: float,
                z_table: float, n: int) -> np.ndarray:  # fmt: skip
    """Tail from ``anchor`` (excluded): up to ``z_top`` right there, straight along ``dir_2`` for
    ``reach``, then (if flat > 0) down to the table and ``flat`` further along it."""
    d3 = np.array([dir_2[0], dir_2[1], 0.0])
    base = np.array([anchor_3[0], anchor_3[1], 0.0])
    keys = [base + 5e-4 * d3 + [0, 0, z_top], base + reach * d3 + [0, 0, z_top]]
    if flat > 0:
        keys += [base + (reach + 0.05) * d3 + [0, 0, z_table], base + (reach + 0.05 + flat) * d3 + [0, 0, z_table]]
    return polyline(keys, n)


def flat_tail(anchor_3: np.ndarray, dir_2: np.ndarray, *, length: float, z_table: float, n: int) -> np.ndarray:
    """Tail from ``anchor`` (excluded) straight along ``dir_2``, sloping to the table within 5 cm."""
    d3 = np.array([dir_2[0], dir_2[1], 0.0])
    first = anchor_3 + 0.2 * min(length, 0.05) * d3
    keys = [first, np.array([*(anchor_3[:2] + min(length, 0.05) * dir_2), z_table])]
    if length > 0.05:
        keys.append(np.array([*(anchor_3[:2] + length * dir_2), z_table]))
    return polyline(keys, n)


def rotate2(v_2: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v_2[0] - s * v_2[1], s * v_2[0] + c * v_2[1]])


def unit2(v: np.ndarray) -> np.ndarray:
    return v[:2] / np.linalg.norm(v[:2])


def rope_lifted_tails(shape: Shape, t0: float, n_total: int, *, reach: float, flat: float) -> np.ndarray:
    """Knot cut open at ``t0``; both ends rise above everything and leave outwards."""
    n_tail = max(4, n_total // 10)
    core = cut_core(shape, t0, n_total - 2 * n_tail)
    h = shape.height
    tails = []
    for anchor, turn, z_top in ((core[-1], 0.45, 2.0 * h), (core[0], -0.45, 2.6 * h)):
        tails.append(
            lifted_tail(anchor, rotate2(unit2(anchor), turn), z_top=z_top, reach=reach, flat=flat,
                        z_table=-1.2 * h, n=n_tail)  # fmt: skip
        )
    return np.concatenate([tails[1][::-1], core, tails[0]])


def rope_flat_tails(shape: Shape, n_total: int, *, tail: float, window: tuple[float, float] | None = None,
                    z_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> np.ndarray:  # fmt: skip
    """Knot opened at its outermost lobe, tails lying on the table radially outwards (crossing
    nothing). ``z_fn(t_k, z_k)`` may rewrite the core's heights (fake knots)."""
    n_tail = max(4, n_total // 10)
    t_end, t_start = window if window is not None else hull_window(shape)
    t_k = t_start + np.linspace(0.0, (t_end - t_start) % TWO_PI, n_total - 2 * n_tail)
    assert_faithful(shape, t_k)
    core = shape(t_k)
    if z_fn is not None:
        core[:, 2] = z_fn(t_k, core[:, 2])
    z_table = -1.2 * shape.height
    end = flat_tail(core[-1], unit2(core[-1]), length=tail, z_table=z_table, n=n_tail)
    start = flat_tail(core[0], unit2(core[0]), length=tail, z_table=z_table, n=n_tail)
    return np.concatenate([start[::-1], core, end])


def braid_closure(word: list[int], n_strands: int, *, per_slot: int = 11, r0: float = 0.06,
                  dr: float = 0.03, h: float = 0.01) -> np.ndarray:  # fmt: skip
    """Closed braid (one component) as a polygon, starting at a slot boundary (a clear cut).

    Generator +-i swaps radial positions i-1 and i within its angular slot; for +i the strand
    moving outwards passes over, for -i under. A cut at a slot boundary is clear of other strands.
    """
    slots = len(word)
    turns = {}
    for start in range(n_strands):
        pos, pts = start, []
        for slot, g in enumerate(word):
            i = abs(g) - 1
            for u in np.arange(per_slot) / per_slot:
                theta = TWO_PI * (slot + u) / slots
                f, bump = (1 - np.cos(np.pi * u)) / 2, h * np.sin(np.pi * u) * np.sign(g)
                if pos == i:
                    r, z = r0 + dr * (i + f), bump
                elif pos == i + 1:
                    r, z = r0 + dr * (i + 1 - f), -bump
                else:
                    r, z = r0 + dr * pos, 0.0
                pts.append((r * np.cos(theta), r * np.sin(theta), z))
            pos = i + 1 if pos == i else i if pos == i + 1 else pos
        turns[start] = (np.array(pts), pos)
    out, pos = [], 0
    for _ in range(n_strands):
        pts, pos = turns[pos]
        out.append(pts)
    assert pos == 0 and len(out) == n_strands, "braid closure must be a knot"
    return np.concatenate(out)


def open_braid(word: list[int], n_strands: int, cut_slot: int = 0, per_slot: int = 11) -> np.ndarray:
    closed = braid_closure(word, n_strands, per_slot=per_slot)
    return np.roll(closed, -cut_slot * per_slot, axis=0)  # the missing last segment is clear


def cycloid_rope(signs: list[int], *, a: float = 0.02, b: float = 0.05, per_loop: int = 40) -> np.ndarray:
    """Straight-ish rope with one Reidemeister-I curl per entry of ``signs`` (over/under)."""
    phi = np.linspace(-np.pi, TWO_PI * len(signs) - np.pi, per_loop * len(signs) + 1)
    loop = np.clip(np.floor((phi + np.pi) / TWO_PI).astype(int), 0, len(signs) - 1)
    z = 0.01 * np.sin(phi) * np.asarray(signs)[loop]
    body = np.stack([a * phi - b * np.sin(phi), -b * np.cos(phi), z], 1)
    lead_in = np.array([body[0] - [0.3, 0, 0], body[0] - [0.15, 0, 0]])
    lead_out = np.array([body[-1] + [0.15, 0, 0], body[-1] + [0.3, 0, 0]])
    return np.concatenate([lead_in, body, lead_out])


# ----------------------------------------------------------------------------------------------
# Knots cut open and closed over the top


SHAPES = {
    "overhand": (trefoil_unit, ALEX_TREFOIL, 3),
    "figure_eight": (figure_eight_unit, ALEX_FIGURE_EIGHT, 5),
}


@pytest.mark.parametrize("name", list(SHAPES))
@pytest.mark.parametrize("mirror", [False, True])
def test_knot_cut_anywhere_without_tails(name: str, mirror: bool) -> None:
    unit, alexander, determinant = SHAPES[name]
    shape = Shape(unit, mirror=mirror)
    for c, t0 in enumerate(clear_cuts(shape)):
        for n in NODE_COUNTS:
            rope = rigid_z(cut_core(shape, t0, n), seed=1000 * c + n)
            result = analyze(rope)
            assert result.knot_type == name, (t0, n, result)
            assert result.alexander == alexander
            assert result.determinant == determinant
            assert result.invariant == "alexander"


@pytest.mark.parametrize("name", list(SHAPES))
@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("tails", ["on_top", "out_to_table"])
def test_knot_cut_anywhere_with_lifted_tails(name: str, mirror: bool, tails: str) -> None:
    unit, alexander, _ = SHAPES[name]
    shape = Shape(unit, mirror=mirror)
    core_crossings = crossing_count(cut_core(shape, clear_cuts(shape)[0], 200))
    extra = 0
    for c, t0 in enumerate(clear_cuts(shape)):
        n = NODE_COUNTS[c % 3]
        if tails == "on_top":
            reach, flat = (0.3 + 0.02 * c) * shape.radius, 0.0
        else:
            reach, flat = 2.2 * shape.radius, (0.0, 0.1, 0.5, 0.8)[c % 4]
        rope = rigid_z(rope_lifted_tails(shape, t0, n, reach=reach, flat=flat), seed=c)
        result = analyze(rope)
        assert result.knot_type == name, (t0, n, result)
        assert result.alexander == alexander
        extra += result.n_crossings - core_crossings
    assert extra > N_CUTS  # the tails really do lie across the core


@pytest.mark.parametrize("name", list(SHAPES))
@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize(("width", "height", "tail"), [(0.3, 0.02, 0.05), (0.3, 0.02, 0.4), (0.06, 0.006, 0.6)])
def test_knot_with_tails_on_the_table(name: str, mirror: bool, width: float, height: float, tail: float) -> None:
    """Loose and tight knots whose tails lie flat on the table and cross nothing."""
    unit, alexander, _ = SHAPES[name]
    shape = Shape(unit, width=width, height=height, mirror=mirror)
    for n in NODE_COUNTS:
        for seed in range(3):
            rope = rigid_z(rope_flat_tails(shape, n, tail=tail), seed=seed)
            result = analyze(rope)
            assert result.knot_type == name, (n, result)
            assert result.alexander == alexander
            assert knot_type(rope) == name


def test_realistic_overhand_matches_the_crossing_pattern_and_other_shapes_do_not() -> None:
    for mirror in (False, True):
        rope = rope_flat_tails(Shape(trefoil_unit, mirror=mirror), 70, tail=0.4)
        assert matches_overhand_pattern(rope)
        assert crossing_count(rope) == 3
    assert not matches_overhand_pattern(rope_flat_tails(Shape(figure_eight_unit), 70, tail=0.4))
    assert not matches_overhand_pattern(cycloid_rope([1, -1, 1]))
    assert not matches_overhand_pattern(fake_overhand())


def test_crossing_pattern_misses_a_tail_lying_across_the_knot_but_the_invariant_does_not() -> None:
    shape = Shape(trefoil_unit)
    misses = 0
    for t0 in clear_cuts(shape)[:12]:
        rope = rope_lifted_tails(shape, t0, 70, reach=2.2 * shape.radius, flat=0.3)
        assert knot_type(rope) == "overhand"
        misses += not matches_overhand_pattern(rope)
    assert misses > 0


# ----------------------------------------------------------------------------------------------
# Other knots and composites


@pytest.mark.parametrize(
    ("word", "n_strands", "alexander", "expected"),
    [
        ([1, 1, 1], 2, ALEX_TREFOIL, "overhand"),
        ([-1, -1, -1], 2, ALEX_TREFOIL, "overhand"),
        ([1, 1, 1, 2], 3, ALEX_TREFOIL, "overhand"),  # Markov stabilisation
        ([1, -2, 1, -2], 3, ALEX_FIGURE_EIGHT, "figure_eight"),
        ([1, 1, 1, 1, 1], 2, ALEX_5_1, "other"),
        ([1, 1, 1, 2, -1, 2], 3, ALEX_5_2, "other"),
        ([1, 1, 1, 2, 2, 2], 3, ALEX_GRANNY, "other"),  # granny knot
        ([1, 1, 1, -2, -2, -2], 3, ALEX_GRANNY, "other"),  # square knot
        ([1], 2, (1,), "unknot"),
        ([1, 2], 3, (1,), "unknot"),
        ([1, -2], 3, (1,), "unknot"),
        ([1, 1, -1, 2, -2, 2], 3, (1,), "unknot"),
    ],
)
def test_braid_closures(word: list[int], n_strands: int, alexander: tuple[int, ...], expected: str) -> None:
    for cut_slot in range(len(word)):
        for seed in range(2):
            rope = rigid_z(open_braid(word, n_strands, cut_slot), seed=seed)
            result = analyze(rope)
            assert result.alexander == alexander, (cut_slot, result)
            assert result.knot_type == expected


def test_five_one_torus_knot_has_the_figure_eight_determinant_but_is_other() -> None:
    shape = Shape(TORUS_2_5)
    for t0 in clear_cuts(shape, 8):
        result = analyze(rigid_z(cut_core(shape, t0, 120), seed=3))
        assert result.determinant == 5
        assert result.alexander == ALEX_5_1
        assert result.knot_type == "other"


def assert_outside_hulls(points_k3: np.ndarray, hulls: list[ConvexHull]) -> None:
    for hull in hulls:
        offsets = points_k3[:, :2] @ hull.equations[:, :2].T + hull.equations[:, 2]
        assert np.all(offsets.max(axis=1) > 0.0), "connecting piece enters a knot's convex hull"


def test_two_overhand_knots_in_series_are_other() -> None:
    """Granny and square knot: two open trefoils joined by a rope piece that crosses nothing."""
    for mirror_second in (False, True):
        halves, hulls = [], []
        for shift, mirror in ((-0.35, False), (0.35, mirror_second)):
            shape = Shape(trefoil_unit, width=0.2, height=0.015, mirror=mirror)
            t_end, t_start = hull_window(shape)
            t_k = t_start + np.linspace(0.0, (t_end - t_start) % TWO_PI, 60)
            assert_faithful(shape, t_k)
            tip = shape(np.array([t_end]))[0] + shape(np.array([t_start]))[0]
            # Turn the opened lobe towards the other knot, then move the knot sideways.
            angle = (0.0 if shift < 0 else np.pi) - np.arctan2(tip[1], tip[0])
            rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
            halves.append(shape(t_k) @ rot.T + [shift, 0, 0])
            _, dense = dense_xy(shape)
            hulls.append(ConvexHull(dense @ rot[:2, :2].T + [shift, 0]))
        left, right = halves
        # The left knot's end runs into the right knot's start; the other two ends are stubs.
        stub_l = flat_tail(left[0], unit2(left[0] - [-0.35, 0, 0]), length=0.02, z_table=-0.02, n=3)
        stub_r = flat_tail(right[-1], unit2(right[-1] - [0.35, 0, 0]), length=0.02, z_table=-0.02, n=3)
        link = polyline([left[-1], right[0]], 12)[1:-1]
        for piece in (stub_l, stub_r, polyline([left[-1], right[0]], 400)[1:-1]):
            assert_outside_hulls(piece, hulls)
        rope = np.concatenate([stub_l[::-1], left, link, right, stub_r])
        for seed in range(4):
            result = analyze(rigid_z(rope, seed=seed))
            assert result.n_crossings == 6
            assert result.alexander == ALEX_GRANNY
            assert result.determinant == 9
            assert result.knot_type == "other"


def test_many_crossings_exact_torus_knot_2_31() -> None:
    """31 essential crossings: floating determinants would fail, exact arithmetic does not."""
    shape = Shape(TORUS_2_31, width=0.4)
    rope = rigid_z(cut_core(shape, 0.01, 600), seed=5)
    result = analyze(rope)
    assert result.reduced_crossings == 31
    assert result.alexander == tuple((-1) ** k for k in range(31))
    assert result.determinant == 31
    assert result.knot_type == "other"


# ----------------------------------------------------------------------------------------------
# Unknots


def test_straight_and_curved_ropes_are_unknots() -> None:
    s = np.linspace(0.0, 1.4, 70)
    straight = np.stack([s, np.zeros_like(s), np.full_like(s, 0.005)], 1)
    s_curve = np.stack([s, 0.2 * np.sin(4 * s), 0.005 + 0.0 * s], 1)
    for rope in (straight, s_curve):
        result = analyze(rigid_z(rope, seed=0))
        assert result.knot_type == "unknot"
        assert result.n_crossings == 0
        assert result.alexander == (1,)
        assert result.determinant == 1
        assert not matches_overhand_pattern(rope)


@pytest.mark.parametrize("signs", [[1], [-1], [1, 1], [1, -1], [-1, 1, -1], [1, 1, 1]])
def test_reidemeister_one_twists_are_unknots(signs: list[int]) -> None:
    rope = cycloid_rope(signs)
    result = analyze(rigid_z(rope, seed=len(signs)))
    assert result.n_crossings == len(signs)
    assert result.reduced_crossings == 0
    assert result.knot_type == "unknot"


def test_circle_like_loop_with_one_crossing_is_unknot() -> None:
    rope = cycloid_rope([1], a=0.01, b=0.1, per_loop=60)
    result = analyze(rope)
    assert result.n_crossings == 1
    assert result.knot_type == "unknot"


def overlay_rope(z_first: float, z_second: float) -> np.ndarray:
    """Strand A along the x axis; the rope loops round and strand B lies across A twice, running
    the same way (a genuine Reidemeister II pattern, not an R I in disguise)."""
    keys = [[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [1.5, 0.6, 0.0], [-0.5, 0.6, 0.0], [-0.5, 0.3, 0.0]]
    x = np.linspace(-0.5, 1.2, 60)
    y = 0.3 - 0.45 * np.exp(-(((x - 0.5) / 0.2) ** 2))
    first = x < 0.5
    z = np.where(first, z_first, z_second)
    b = np.stack([x, y, z], 1)
    return np.concatenate([polyline([np.array(k) for k in keys], 70), b[1:]])


@pytest.mark.parametrize("z_b", [0.01, -0.01])
def test_strand_lying_across_another_is_unknot(z_b: float) -> None:
    result = analyze(rigid_z(overlay_rope(z_b, z_b), seed=7))
    assert result.n_crossings == 2
    assert result.knot_type == "unknot"


@pytest.mark.parametrize(("z_first", "z_second", "expected"), [(0.01, -0.01, "overhand"), (-0.01, 0.01, "unknot")])
def test_end_hooked_around_a_strand(z_first: float, z_second: float, expected: str) -> None:
    """Over A then under A: the end closes a loop, dives under its edge and ends inside it, so
    the closing arc rising from the end threads the loop from below -- an overhand knot. Under
    then over: the end comes back on top of the loop and nothing is threaded."""
    result = analyze(rigid_z(overlay_rope(z_first, z_second), seed=7))
    assert result.n_crossings == 2
    assert result.knot_type == expected


@pytest.mark.parametrize("exit_z", ["over", "under", "alternating"])
def test_spiral_with_exit_across_the_turns_is_unknot(exit_z: str) -> None:
    theta = np.linspace(0, 6 * np.pi, 200)
    r = 0.3 - 0.04 * theta / np.pi
    spiral = np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros_like(theta)], 1)
    exit_r = np.linspace(r[-1] + 0.01, 0.4, 40)
    angle = 6 * np.pi + 0.7
    heights = {"over": np.full(40, 0.01), "under": np.full(40, -0.01)}
    heights["alternating"] = 0.01 * np.sign(np.sin(exit_r / 0.08 * np.pi) + 0.1)
    exit_ = np.stack([exit_r * np.cos(angle), exit_r * np.sin(angle), heights[exit_z]], 1)
    rope = np.concatenate([spiral, exit_])
    result = analyze(rope)
    assert result.n_crossings == 3
    assert result.knot_type == "unknot"


@pytest.mark.parametrize("z_step", [0.0, 0.001, -0.001])
def test_rope_ending_inside_a_spiral_is_unknot(z_step: float) -> None:
    """The closing arc must cross every turn to get out; passing over them, it unknots nothing."""
    theta = np.linspace(0, 6 * np.pi, 240)
    r = 0.3 - 0.045 * theta / np.pi
    rope = np.stack([r * np.cos(theta), r * np.sin(theta), z_step * theta], 1)
    for seed in range(3):
        result = analyze(rigid_z(rope, seed=seed))
        assert result.n_crossings == 0
        assert result.n_closure_crossings >= 2
        assert result.knot_type == "unknot"


@pytest.mark.parametrize("unit", [trefoil_unit, figure_eight_unit, TORUS_2_5])
@pytest.mark.parametrize("rising", [True, False])
def test_knot_projections_with_monotone_height_are_unknots(unit: Callable[[np.ndarray], np.ndarray],
                                                           rising: bool) -> None:  # fmt: skip
    """A rope whose height only ever rises (falls) is unknotted, whatever its crossings."""
    shape = Shape(unit)
    for t0 in clear_cuts(shape, 6):
        rope = cut_core(shape, t0, 90)
        rope[:, 2] = np.linspace(0.0, 0.05, 90) if rising else np.linspace(0.05, 0.0, 90)
        result = analyze(rigid_z(rope, seed=11))
        assert result.n_crossings >= 3
        assert result.knot_type == "unknot"


# Under-pass of one trefoil crossing (found with scipy.optimize.fsolve on the projection); its
# partner pass is at t = 1.823477 and lies 1.45 higher.
TREFOIL_UNDER_T, TREFOIL_OVER_T = 4.459709, 1.823477


def fake_overhand(mirror: bool = False) -> np.ndarray:
    """An overhand lookalike with one crossing flipped: its under-pass is lifted above everything."""

    def lift(t_k: np.ndarray, z_k: np.ndarray) -> np.ndarray:
        dt = (t_k - TREFOIL_UNDER_T + np.pi) % TWO_PI - np.pi
        return z_k + (-1 if mirror else 1) * 0.06 * np.exp(-((dt / 0.15) ** 2))

    return rope_flat_tails(Shape(trefoil_unit, mirror=mirror), 100, tail=0.4, z_fn=lift)


def test_fake_overhand_with_one_crossing_flipped_is_unknot() -> None:
    xy_under, xy_over = trefoil_unit(np.array([TREFOIL_UNDER_T, TREFOIL_OVER_T]))[:, :2]
    assert np.linalg.norm(xy_under - xy_over) < 1e-5
    for mirror in (False, True):
        rope = fake_overhand(mirror)
        result = analyze(rigid_z(rope, seed=2))
        assert result.n_crossings == 3
        assert result.knot_type == "unknot"


# ----------------------------------------------------------------------------------------------
# Invariance and consistency on random ropes


def random_rope(seed: int, n: int = 120, modes: int = 8) -> np.ndarray:
    """A random smooth open curve with many crossings (random Fourier modes)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 0.9 * TWO_PI, n)
    k = np.arange(1, modes + 1)[:, None]

    def series(amplitude: np.ndarray) -> np.ndarray:
        return (amplitude * np.cos(k * t + rng.uniform(0, TWO_PI, (modes, 1)))).sum(0)

    x, y = (series(rng.normal(0, 0.3, (modes, 1)) / np.sqrt(k)) for _ in range(2))
    return np.stack([x, y, series(rng.normal(0, 0.03, (modes, 1)))], 1)


def test_random_ropes_are_invariant_under_motions_reversal_reflection_and_resampling() -> None:
    """Same closed curve -> same polynomial. (Mirroring z is *not* such a motion: it turns the
    closing arc above everything into one below everything, which may change the knot.)"""
    seen = set()
    for seed in range(40):
        rope = random_rope(seed)
        ref = analyze(rope)
        seen.add(ref.alexander)
        midpoints = np.empty((2 * len(rope) - 1, 3))
        midpoints[0::2] = rope
        midpoints[1::2] = 0.5 * (rope[1:] + rope[:-1])
        variants = [rigid_z(rope, seed=100 + seed), rigid_z(rope, seed=200 + seed), 1000.0 * rope, 1e-3 * rope,
                    midpoints, np.repeat(rope, 2, axis=0)]  # fmt: skip
        for variant in variants:
            result = analyze(variant)
            assert result.alexander == ref.alexander, seed
            assert result.n_crossings == ref.n_crossings, seed
        for variant in (rope[::-1], rope * [-1, 1, 1]):  # reversal, reflection in a vertical plane
            assert analyze(variant).alexander == ref.alexander, seed
    assert len(seen) >= 5  # the family really contains knots


def test_crossings_found_in_blocks_match_all_at_once() -> None:
    xy = random_rope(0, n=300)[:, :2]
    ref = crossings.rope_pairs(xy)
    for chunk in (7, 64, 299):
        got = crossings.rope_pairs(xy, row_chunk=chunk)
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    assert len(ref[0]) > 20


def test_long_rope_uses_blocks_and_classifies() -> None:
    shape = Shape(TORUS_2_5)
    result = analyze(cut_core(shape, clear_cuts(shape, 1)[0], 2500))
    assert result.alexander == ALEX_5_1


def test_find_crossings_geometry() -> None:
    rope = rope_flat_tails(Shape(trefoil_unit), 70, tail=0.2)
    found = find_crossings(rope)
    assert len(found) == crossing_count(rope) == analyze(rope).n_crossings == 3
    for c in found:
        assert c.j >= c.i + 2
        assert 0.0 <= c.s_i <= 1.0 and 0.0 <= c.s_j <= 1.0
        p_i = rope[c.i] + c.s_i * (rope[c.i + 1] - rope[c.i])
        p_j = rope[c.j] + c.s_j * (rope[c.j + 1] - rope[c.j])
        np.testing.assert_allclose(p_i[:2], c.position, atol=1e-6)
        np.testing.assert_allclose(p_j[:2], c.position, atol=1e-6)
        assert (p_i[2] > p_j[2]) == c.i_over
        d_over, d_under = (rope[c.i + 1] - rope[c.i], rope[c.j + 1] - rope[c.j])[:: 1 if c.i_over else -1]
        assert c.sign == np.sign(d_over[0] * d_under[1] - d_over[1] * d_under[0])
    # A trefoil's crossings all have the same sign, flipped by the mirror image.
    assert len({c.sign for c in found}) == 1
    mirrored = find_crossings(rope_flat_tails(Shape(trefoil_unit, mirror=True), 70, tail=0.2))
    assert {c.sign for c in mirrored} == {-found[0].sign}


# ----------------------------------------------------------------------------------------------
# Degenerate input


def test_duplicate_consecutive_nodes() -> None:
    rope = rope_flat_tails(Shape(trefoil_unit), 70, tail=0.3)
    doubled = np.repeat(rope, 2, axis=0)
    assert knot_type(doubled) == "overhand"
    assert crossing_count(doubled) == 3
    by_index = {(c.i, c.j): c for c in find_crossings(rope)}
    for c in find_crossings(doubled):  # indices refer to the real (non-zero) segments
        original = by_index[(c.i // 2, c.j // 2)]
        assert c.i % 2 == 1 and c.j % 2 == 1
        assert c.over // 2 == original.over and c.sign == original.sign
        np.testing.assert_allclose(c.position, original.position, atol=1e-9)
    assert knot_type(np.zeros((6, 3))) == "unknot"
    vertical = np.array([[0, 0, 0], [0, 0, 0.1], [0, 0, 0.2], [0, 0, 0.3]], dtype=float)
    assert analyze(vertical).n_crossings == 0


def test_vertical_pieces_keep_their_heights() -> None:
    """A vertical piece projects to a point; the segments on either side keep their own heights.

    The hooked rope's second crossing lies between B's nodes m and m + 1. B drops vertically from
    above A to below A at node m (crossing under: overhand) or at node m + 1 (crossing over: the
    strand merely lies across A, unknot)."""
    base = overlay_rope(0.01, 0.01)
    b0 = len(base) - 59  # first node of strand B (after the skipped duplicate)
    x_b = base[b0:, 0]
    m = b0 + int(np.searchsorted(x_b, 0.5 + 0.2 * np.sqrt(np.log(1.5)))) - 1
    for drop_at, expected in ((m, "overhand"), (m + 1, "unknot")):
        rope = base.copy()
        rope[drop_at + 1 :, 2] = -0.01
        rope = np.insert(rope, drop_at + 1, rope[drop_at] * [1, 1, 0] + [0, 0, -0.01], axis=0)
        result = analyze(rigid_z(rope, seed=1))
        assert result.n_crossings == 2
        assert result.knot_type == expected
    # Degenerate braid closure: at every crossing both strands have a node at the same xy.
    for word, n_strands, alexander in (([1, 1, 1], 2, ALEX_TREFOIL), ([1, -2, 1, -2], 3, ALEX_FIGURE_EIGHT)):
        rope = open_braid(word, n_strands, per_slot=12)
        assert analyze(rope).alexander == alexander


def test_crossings_exactly_at_nodes() -> None:
    # Rope along x; then up and back down across it, exactly through node (1, 0).
    for through in ([[1.0, 1.0, 0.1], [1.0, -1.0, 0.1]], [[1.0, 1.0, 0.1], [1.0, 0.0, 0.1], [1.0, -1.0, 0.1]]):
        rope = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0.05], *through, [1, -2, 0.1]], dtype=float)
        result = analyze(rope)
        assert result.n_crossings == 1
        assert result.knot_type == "unknot"
        assert analyze(rope) == result
    # A trefoil with a node inserted exactly at each crossing point, on both strands.
    rope = rope_flat_tails(Shape(trefoil_unit), 70, tail=0.3)
    inserts = []
    for c in find_crossings(rope):
        for seg, s in ((c.i, c.s_i), (c.j, c.s_j)):
            p = rope[seg] + s * (rope[seg + 1] - rope[seg])
            inserts.append((seg, np.array([c.position[0], c.position[1], p[2]])))
    for seg, p in sorted(inserts, key=lambda item: -item[0]):
        rope = np.insert(rope, seg + 1, p, axis=0)
    assert knot_type(rope) == "overhand"
    assert crossing_count(rope) == 3


def test_collinear_overlaps_and_flat_ropes_are_deterministic() -> None:
    folded = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 0.01], [0.2, 0, 0.01], [-0.3, 0, 0.01]], dtype=float)
    assert knot_type(folded) == "unknot"
    assert analyze(folded) == analyze(folded.copy())
    # A perfectly flat knot diagram has no over/under: ties go to the later strand (unknot).
    flat = cut_core(Shape(trefoil_unit), clear_cuts(Shape(trefoil_unit))[0], 70)
    flat[:, 2] = 0.0
    assert knot_type(flat) == "unknot"
    assert [c.over == c.j for c in find_crossings(flat)] == [True] * 3


def test_grid_ropes_full_of_exact_degeneracies() -> None:
    """Nodes on a 4 x 4 grid: coincident nodes, crossings at nodes, collinear overlaps everywhere.

    With the height rising (falling) along the rope it is unknotted whatever the projection, in
    all four exact quarter-turns. Random heights: no error and deterministic answers."""
    rng = np.random.default_rng(1)
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    needed_fallback = 0
    for _ in range(150):
        n = int(rng.integers(4, 14))
        xy = rng.integers(0, 4, (n, 2)).astype(float)
        for z in (0.01 * np.arange(n), -0.01 * np.arange(n)):
            rope = np.column_stack([xy, z])
            for k in range(4):
                assert knot_type(rope @ np.linalg.matrix_power(quarter, k).T) == "unknot"
        rope = np.column_stack([xy, rng.uniform(0.0, 1.0, n)])
        assert analyze(rope) == analyze(rope.copy())
        try:
            classify._analyze(crossings.projected(rope))
        except gauss_alexander.InconsistentDiagram:
            needed_fallback += 1
    assert needed_fallback > 0  # the fallback jitters really were exercised


def test_tiny_ropes() -> None:
    assert knot_type(np.array([[0, 0, 0], [1, 0, 0]], dtype=float)) == "unknot"
    assert crossing_count(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], dtype=float)) == 0
    rope = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.1], [0.5, -1, 0.1]], dtype=float)
    assert analyze(rope).n_crossings == 1
    assert knot_type(rope) == "unknot"


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((1, 3)),
        np.zeros((0, 3)),
        np.zeros((5, 2)),
        np.zeros((5, 3, 1)),
        np.array([[0, 0, 0], [np.nan, 0, 0], [1, 1, 1]]),
        np.array([[0, 0, 0], [np.inf, 0, 0]]),
        [[0, 0, 0], [1, 1]],
        [["a", "b", "c"], ["d", "e", "f"]],
    ],
)
def test_bad_input_raises_value_error(bad: object) -> None:
    for fn in (knot_type, analyze, find_crossings, crossing_count, matches_overhand_pattern):
        with pytest.raises(ValueError):
            fn(bad)  # type: ignore[arg-type]


def test_speed_of_a_70_node_rope() -> None:
    rope = rope_flat_tails(Shape(trefoil_unit), 70, tail=0.4)
    analyze(rope)
    best = np.inf
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(50):
            analyze(rope)
        best = min(best, (time.perf_counter() - start) / 50)
    assert best < 5e-3


# ----------------------------------------------------------------------------------------------
# Gauss-code simplification


def test_reidemeister_simplification_of_gauss_codes() -> None:
    o, u = True, False
    simplify = gauss_alexander.simplify
    # Nested R I kinks, also across the wrap-around of a closed curve.
    assert simplify([(0, o), (1, u), (1, o), (0, u)], cyclic=True) == []
    assert simplify([(0, o), (1, u), (2, o), (2, u), (1, o), (3, u), (0, u), (3, o)][::-1], cyclic=True) == []
    # R II, strands running the same way and opposite ways.
    assert simplify([(0, o), (1, o), (2, u), (0, u), (1, u), (2, o)], cyclic=True) == []
    assert simplify([(0, o), (1, o), (2, u), (1, u), (0, u), (2, o)], cyclic=True) == []
    # The trefoil and figure-eight codes are reduced already.
    trefoil = [(0, o), (1, u), (2, o), (0, u), (1, o), (2, u)]
    assert simplify(trefoil, cyclic=True) == trefoil
    figure_eight = [(0, o), (1, u), (2, o), (3, u), (1, o), (0, u), (3, o), (2, u)]
    assert simplify(figure_eight, cyclic=True) == figure_eight
    # Open rope: the ends are not joined.
    assert simplify([(0, o), (1, u), (0, u), (1, o)], cyclic=False) == [(0, o), (1, u), (0, u), (1, o)]
    assert simplify([(0, o), (1, u), (0, u), (1, o)], cyclic=True) == []


def test_alexander_polynomial_of_gauss_codes() -> None:
    # Signed Gauss codes from the knot tables (+c over, -c under).
    alexander = gauss_alexander.alexander
    assert alexander([1, -2, 3, -1, 2, -3], [1, 1, 1]) == ALEX_TREFOIL
    assert alexander([1, -2, 3, -1, 2, -3], [-1, -1, -1]) == ALEX_TREFOIL
    figure_eight = [1, -2, 3, -1, 4, -3, 2, -4]
    assert alexander(figure_eight, [-1, 1, 1, -1]) == ALEX_FIGURE_EIGHT
    assert alexander(figure_eight, [1, -1, -1, 1]) == ALEX_FIGURE_EIGHT  # mirror image
    assert alexander([-g for g in figure_eight], [1, -1, -1, 1]) == ALEX_FIGURE_EIGHT  # seen from below
    assert alexander([1, -2, 3, -4, 5, -1, 2, -3, 4, -5], [1] * 5) == ALEX_5_1
    assert alexander([], []) == (1,)
    with pytest.raises(RuntimeError):
        alexander([1, -2, 3, -1, 2, -3], [1, -1, 1])  # not realisable: inconsistent signs
