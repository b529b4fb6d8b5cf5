"""The scripted figure-eight teacher (EXPERIMENTAL: the recipe does not tie the knot yet).

Index letters: n = rope node. Coordinates are in the rope frame (``core.teacher.base.RopeFrame``) of
the rope at the start of each step, in metres for a 1.4 m rope; "the end" is the last node's end.

Intended recipe (four steps, each planned from the true nodes at its start):

0. ``make_loop``: like the overhand teacher's first step, but the right gripper takes the rope at
   ``cross_fraction`` (not the end) so that a long tail remains after the loop's crossing: the left
   gripper takes the rope at ``apex_fraction``, both carry it up-left (the right point keeps its
   offset from the apex), the left lays the apex at ``apex_xy`` and leaves, the right swings its
   point over the top of the hook and down across the standing part to ``cross_xy``.
1. ``wrap``: the left gripper lifts the standing part just before the loop's crossing
   (``wrap_fraction``) into a tent; the right gripper takes the end and drags it low around and
   under the tent, laying it on the loop's side of the standing part (the extra half turn).
2. ``thread``: the left gripper lifts the loop's first quarter into a tent; the right gripper
   carries the end high over the loop's last quarter into the loop, down, and low out under the
   tent: four alternating crossings, a figure-eight.
3. ``tighten``: both grippers take the ends and pull them ``pull`` apart, slowly.

Status (see the report of the developer who wrote it): the step trajectories are valid and
deterministic, but in the simulator step 0 does not yet produce a clean single loop (the swing pulls
the loop strand taut), so the success rate is 0 for now.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.knots import find_crossings
from core.sim.motions import MotionLimits, Waypoint, park, top_down
from core.sim.params import FIGURE_EIGHT_ROPE
from core.teacher.base import (
    FREE_LIMITS,
    PULL_LIMITS,
    KnotScript,
    RopeFrame,
    StepError,
    approach,
    grasp,
    lay,
    new_plan,
    node_at_fraction,
    place_z,
    tangent_yaw,
)
from core.trajectory import GRIPPER_CLOSED, BimanualTrajectory, GripperName

SWING_LIMITS = MotionLimits(speed=0.2)  # swinging rope round: it trails freely


@dataclass(frozen=True)
class FigureEightParams:
    """One figure-eight demonstration's recipe (rope-frame metres for a 1.4 m rope)."""

    apex_fraction: float = 0.5
    apex_xy: tuple[float, float] = (-0.1, 0.2)
    loop_lift: float = 0.05
    cross_fraction: float = 0.75
    swing_lift: float = 0.05
    swing_via: tuple[tuple[float, float], ...] = ((0.1, 0.35), (-0.2, 0.38), (-0.4, 0.15))
    cross_xy: tuple[float, float] = (-0.35, -0.15)
    end_inset: int = 3  # the end is grasped this many links in
    wrap_fraction: float = 0.16
    wrap_below: tuple[tuple[float, float], ...] = ((-0.42, -0.12), (-0.5, -0.1))
    wrap_end_xy: tuple[float, float] = (-0.5, 0.12)
    tent: float = 0.07
    low: float = 0.012
    over: float = 0.08  # height at which the end is carried over a strand
    outside: float = 0.6
    pull: float = 0.12
    pull_lift: float = 0.02


NOMINAL = FigureEightParams()


def _jitter(xy: tuple[float, float], rng: np.random.Generator, r: float) -> tuple[float, float]:
    return (float(xy[0] + rng.uniform(-r, r)), float(xy[1] + rng.uniform(-r, r)))


class FigureEightScript(KnotScript):
    task = "figure_eight"
    goal = "figure_eight"
    n_steps = 4
    step_names = ("make_loop", "wrap", "thread", "tighten")
    rope = FIGURE_EIGHT_ROPE

    def default_params(self) -> FigureEightParams:
        return NOMINAL

    def sample_params(self, rng: np.random.Generator) -> FigureEightParams:
        """Ranges around ``NOMINAL`` (not yet validated: the nominal recipe does not succeed yet):
        fractions +-0.02, target points +-2 cm per axis, heights as below, pull 0.10-0.14 m."""
        u = rng.uniform
        n = NOMINAL
        return FigureEightParams(
            apex_fraction=float(n.apex_fraction + u(-0.02, 0.02)),
            apex_xy=_jitter(n.apex_xy, rng, 0.02),
            loop_lift=float(u(0.04, 0.06)),
            cross_fraction=float(n.cross_fraction + u(-0.02, 0.02)),
            swing_lift=float(u(0.045, 0.06)),
            swing_via=tuple(_jitter(xy, rng, 0.02) for xy in n.swing_via),
            cross_xy=_jitter(n.cross_xy, rng, 0.02),
            wrap_fraction=float(n.wrap_fraction + u(-0.02, 0.02)),
            wrap_below=tuple(_jitter(xy, rng, 0.01) for xy in n.wrap_below),
            wrap_end_xy=_jitter(n.wrap_end_xy, rng, 0.02),
            tent=float(u(0.06, 0.08)),
            low=float(u(0.010, 0.014)),
            over=float(u(0.07, 0.09)),
            outside=float(u(0.5, 0.7)),
            pull=float(u(0.10, 0.14)),
        )

    def plan(self, step: int, nodes_n3: np.ndarray, params: FigureEightParams) -> BimanualTrajectory:
        nodes = np.asarray(nodes_n3, float)
        return (make_loop, wrap, thread, tighten)[step](nodes, params)


def make_loop(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    f = RopeFrame(nodes)
    z = place_z(FIGURE_EIGHT_ROPE)
    ka = node_at_fraction(nodes, p.apex_fraction)
    kc = node_at_fraction(nodes, p.cross_fraction)
    pa, ya = nodes[ka], tangent_yaw(nodes, ka)
    pc, yc = nodes[kc], tangent_yaw(nodes, kc)
    apex = f.to_world(p.apex_xy, p.loop_lift)
    carried = pc + (apex - pa)
    carried[2] = p.loop_lift
    plan = new_plan()
    plan.move_both(l=[approach(pa, ya)], r=[approach(pc, yc)], limits=FREE_LIMITS)
    plan.move_both(l=grasp(pa, ya, p.loop_lift), r=grasp(pc, yc, p.loop_lift))
    plan.move_both(l=[top_down(apex, ya, GRIPPER_CLOSED)], r=[top_down(carried, yc, GRIPPER_CLOSED)])
    plan.move("l", lay(apex, ya, z=z))
    via = [f.to_world(xy, p.swing_lift) for xy in (*p.swing_via, p.cross_xy)]
    plan.move_both(l=[park("l")], r=[top_down(v, yc, GRIPPER_CLOSED) for v in via], limits=SWING_LIMITS)
    plan.move("r", lay(via[-1], yc, z=z))
    plan.move("r", [park("r")], limits=FREE_LIMITS)
    return plan.trajectory()


def wrap(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    f = RopeFrame(nodes)
    z = place_z(FIGURE_EIGHT_ROPE)
    kb = node_at_fraction(nodes, p.wrap_fraction)
    ke = len(nodes) - 1 - p.end_inset
    pb, yb = nodes[kb], tangent_yaw(nodes, kb)
    pe, ye = nodes[ke], tangent_yaw(nodes, ke)
    plan = new_plan()
    plan.move("l", [approach(pb, yb)], limits=FREE_LIMITS)
    plan.move("l", grasp(pb, yb, p.tent))
    plan.move("r", [approach(pe, ye)], limits=FREE_LIMITS)
    below = [top_down(f.to_world(xy, p.low), ye, GRIPPER_CLOSED) for xy in p.wrap_below]
    plan.move("r", [*grasp(pe, ye, p.low), *below, *lay(f.to_world(p.wrap_end_xy, z), ye, z=z)])
    plan.move("l", lay(pb, yb, z=z))
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()


def thread(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    """Needs a loop: raises ``StepError`` if the rope does not cross itself."""
    nodes = np.asarray(nodes_n3, float)
    crossings = find_crossings(nodes)
    if not crossings:
        raise StepError("thread needs a loop, the rope does not cross itself")
    c = min(crossings, key=lambda c: c.j - c.i)  # the innermost loop
    i, j = c.i, c.j
    if j - i < 4:
        raise StepError(f"the innermost loop (nodes {i}..{j}) is too small to thread")
    centre = nodes[i + 1 : j + 1].mean(axis=0)
    a = i + (j - i) // 4  # the loop's first quarter: the end passes under it
    pa, ya = nodes[a], tangent_yaw(nodes, a)
    k = len(nodes) - 1 - p.end_inset
    pt, yt = nodes[k], tangent_yaw(nodes, k)
    out_a = pa + p.outside * (pa - centre)
    z = place_z(FIGURE_EIGHT_ROPE)
    plan = new_plan()
    plan.move("l", [approach(pa, ya)], limits=FREE_LIMITS)
    plan.move("l", grasp(pa, ya, p.tent))
    plan.move("r", [approach(pt, yt)], limits=FREE_LIMITS)
    plan.move("r", [*grasp(pt, yt, p.over),
                    top_down([centre[0], centre[1], p.over], yt, GRIPPER_CLOSED),
                    top_down([centre[0], centre[1], p.low], yt, GRIPPER_CLOSED),
                    top_down([out_a[0], out_a[1], p.low], yt, GRIPPER_CLOSED), *lay(out_a, yt, z=z)])
    plan.move("l", lay(pa, ya, z=z))
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()


def tighten(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    """Both grippers take the ends and pull them ``pull`` apart, away from the knot, slowly."""
    nodes = np.asarray(nodes_n3, float)
    knot_centre = nodes[len(nodes) // 4 : 3 * len(nodes) // 4].mean(axis=0)
    kl, kr = p.end_inset, len(nodes) - 1 - p.end_inset
    z = place_z(FIGURE_EIGHT_ROPE)
    grips: dict[GripperName, list[Waypoint]] = {}
    pulls: dict[GripperName, list[Waypoint]] = {}
    approaches: dict[GripperName, list[Waypoint]] = {}
    ends: tuple[tuple[GripperName, int], ...] = (("l", kl), ("r", kr))
    for g, k in ends:
        d = nodes[k] - knot_centre
        d = np.array([d[0], d[1], 0.0])
        d /= max(float(np.linalg.norm(d)), 1e-9)
        pk, yk = nodes[k], tangent_yaw(nodes, k)
        approaches[g] = [approach(pk, yk)]
        grips[g] = grasp(pk, yk, p.pull_lift)
        target = pk + p.pull * d
        pulls[g] = [top_down([target[0], target[1], pk[2] + p.pull_lift], yk, GRIPPER_CLOSED), *lay(target, yk, z=z)]
    plan = new_plan()
    plan.move_both(l=approaches["l"], r=approaches["r"], limits=FREE_LIMITS)
    plan.move_both(l=grips["l"], r=grips["r"])
    plan.move_both(l=pulls["l"][:1], r=pulls["r"][:1], limits=PULL_LIMITS)
    plan.move_both(l=pulls["l"][1:], r=pulls["r"][1:])
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()
