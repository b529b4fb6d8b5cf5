"""The scripted overhand teacher: three bimanual steps computed from the true rope nodes.

Index letters: n = rope node. Coordinates are in the rope frame (``core.teacher.base.RopeFrame``),
for a 1.4 m rope; "the end" is the last node's end of the rope (two links in, where it is grasped).

0. ``make_loop``: the left gripper takes the rope at ``apex_fraction`` of its length and the right
   gripper the end; together they carry the tail up-left (the end keeps its offset from the apex
   point), the left gripper lays the apex down at ``apex_xy``, then the right one swings the end over
   the top of the hook and down across the standing part to ``cross_xy``: a loop whose crossing has
   the end on top.
1. ``pass_through``: the left gripper lifts the first half of the loop into a tent; the right gripper
   drags the end low under it into the loop, lifts it over the second half of the loop and lays it
   outside: three alternating crossings, an overhand knot.
2. ``pull_tight``: both grippers take the two ends and pull them ``pull`` apart, slowly, away from
   the knot, then release (a partial tightening: the knot need not be pulled hard to count).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.demos.trajectory import GRIPPER_CLOSED, BimanualTrajectory, GripperName
from core.knots import analyze, find_crossings
from core.sim.motions import MotionLimits, Waypoint, park, top_down
from core.sim.params import OVERHAND_ROPE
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


@dataclass(frozen=True)
class OverhandParams:
    """One overhand demonstration's recipe (rope-frame metres for a 1.4 m rope)."""

    apex_fraction: float = 5 / 7
    apex_xy: tuple[float, float] = (0.1, 0.2)
    loop_lift: float = 0.05
    end_inset: int = 2  # the end is grasped this many links in
    swing_lift: float = 0.06
    swing_via: tuple[tuple[float, float], ...] = ((0.3, 0.35), (0.0, 0.38), (-0.2, 0.15))
    cross_xy: tuple[float, float] = (-0.15, -0.12)
    tent: float = 0.07
    low: float = 0.012
    outside: float = 0.6
    pull: float = 0.15
    pull_lift: float = 0.02


NOMINAL = OverhandParams()
# swinging the end round: the rope trails freely
SWING_LIMITS = MotionLimits(speed=0.6, angular_speed=4.5, opening_speed=0.3)


class OverhandScript(KnotScript):
    task = "overhand"
    goal = "overhand"
    n_steps = 3
    step_names = ("make_loop", "pass_through", "pull_tight")
    rope = OVERHAND_ROPE

    def default_params(self) -> OverhandParams:
        return NOMINAL

    def sample_params(self, rng: np.random.Generator) -> OverhandParams:
        u = rng.uniform
        jitter = 0.03
        return OverhandParams(
            apex_fraction=float(NOMINAL.apex_fraction + u(-0.03, 0.03)),
            apex_xy=(float(NOMINAL.apex_xy[0] + u(-jitter, jitter)), float(NOMINAL.apex_xy[1] + u(-jitter, jitter))),
            loop_lift=float(u(0.04, 0.06)),
            swing_lift=float(u(0.05, 0.07)),
            swing_via=tuple((float(x + u(-0.02, 0.02)), float(y + u(-0.02, 0.02))) for x, y in NOMINAL.swing_via),
            cross_xy=(float(NOMINAL.cross_xy[0] + u(-jitter, jitter)), float(NOMINAL.cross_xy[1] + u(-jitter, jitter))),
            tent=float(u(0.06, 0.08)),
            low=float(u(0.010, 0.014)),
            outside=float(u(0.5, 0.7)),
            pull=float(u(0.10, 0.16)),
        )

    def plan(self, step: int, nodes_n3: np.ndarray, params: OverhandParams) -> BimanualTrajectory:
        if step == 0:
            return make_loop(nodes_n3, params)
        if step == 1:
            return pass_through(nodes_n3, params)
        return pull_tight(nodes_n3, params)

    def check(self, step: int, nodes_n3: np.ndarray) -> bool:
        if step == 0:
            return loop_with_end_on_top(nodes_n3)
        return analyze(nodes_n3).knot_type == "overhand"


def loop_with_end_on_top(nodes_n3: np.ndarray) -> bool:
    """Exactly one crossing, and the end's strand lies on top of it."""
    cs = find_crossings(nodes_n3)
    return len(cs) == 1 and cs[0].over == cs[0].j


def make_loop(nodes_n3: np.ndarray, p: OverhandParams = NOMINAL) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    f = RopeFrame(nodes)
    z = place_z(OVERHAND_ROPE)
    ka = node_at_fraction(nodes, p.apex_fraction)
    ke = len(nodes) - 1 - p.end_inset
    pa, ya = nodes[ka], tangent_yaw(nodes, ka)
    pe, ye = nodes[ke], tangent_yaw(nodes, ke)
    apex = f.to_world(p.apex_xy, p.loop_lift)
    end_carried = pe + (apex - pa)
    end_carried[2] = p.loop_lift
    plan = new_plan()
    plan.move_both(l=[approach(pa, ya)], r=[approach(pe, ye)], limits=FREE_LIMITS)
    plan.move_both(l=grasp(pa, ya, p.loop_lift), r=grasp(pe, ye, p.loop_lift))
    plan.move_both(l=[top_down(apex, ya, GRIPPER_CLOSED)], r=[top_down(end_carried, ye, GRIPPER_CLOSED)])
    plan.move("l", lay(apex, ya, z=z))
    via = [f.to_world(xy, p.swing_lift) for xy in (*p.swing_via, p.cross_xy)]
    # the left gripper leaves (upwards, out of the swing's way) while the right one swings
    plan.move_both(l=[park("l")], r=[top_down(v, ye, GRIPPER_CLOSED) for v in via], limits=SWING_LIMITS)
    plan.move("r", lay(via[-1], ye, z=z))
    return plan.trajectory()


def pass_through(nodes_n3: np.ndarray, p: OverhandParams = NOMINAL) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    crossings = find_crossings(nodes)
    if not crossings:
        raise StepError("pass_through needs a loop, the rope does not cross itself")
    c = min(crossings, key=lambda c: c.j - c.i)  # the innermost loop
    i, j = c.i, c.j
    centre = nodes[i + 1 : j + 1].mean(axis=0)
    centre[2] = p.low
    a, b = i + (j - i) // 4, i + 3 * (j - i) // 4
    pa, pb = nodes[a], nodes[b]
    ya = tangent_yaw(nodes, a)
    k = len(nodes) - 1 - p.end_inset
    pt, yt = nodes[k], tangent_yaw(nodes, k)
    outside_a = pa + p.outside * (pa - centre)
    outside_a[2] = p.low
    outside_b = pb + p.outside * (pb - centre)
    z = place_z(OVERHAND_ROPE)
    plan = new_plan()
    plan.move("l", [approach(pa, ya)], limits=FREE_LIMITS)
    plan.move("l", grasp(pa, ya, p.tent))
    plan.move("r", [approach(pt, yt)], limits=FREE_LIMITS)
    plan.move("r", [*grasp(pt, yt, p.low), top_down(outside_a, yt, GRIPPER_CLOSED),
                    top_down(centre, yt, GRIPPER_CLOSED), top_down(centre + [0.0, 0.0, 0.08], yt, GRIPPER_CLOSED),
                    top_down([outside_b[0], outside_b[1], 0.08], yt, GRIPPER_CLOSED), *lay(outside_b, yt, z=z)])
    plan.move("l", lay(pa, ya, z=z))
    return plan.trajectory()


def pull_tight(nodes_n3: np.ndarray, p: OverhandParams = NOMINAL) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    knot_centre = nodes[len(nodes) // 4 :].mean(axis=0)
    kl, kr = p.end_inset, len(nodes) - 1 - p.end_inset
    ends: dict[GripperName, tuple[int, np.ndarray]] = {"l": (kl, nodes[kl] - nodes[kl + 6]),
                                                       "r": (kr, nodes[kr] - knot_centre)}
    grips: dict[GripperName, list[Waypoint]] = {}
    pulls: dict[GripperName, list[Waypoint]] = {}
    approaches: dict[GripperName, list[Waypoint]] = {}
    z = place_z(OVERHAND_ROPE)
    for g, (k, d) in ends.items():
        d = np.array([d[0], d[1], 0.0])
        d /= max(float(np.linalg.norm(d)), 1e-9)
        pk, yaw = nodes[k], tangent_yaw(nodes, k)
        approaches[g] = [approach(pk, yaw)]
        grips[g] = grasp(pk, yaw, p.pull_lift)
        target = pk + p.pull * d
        pulls[g] = [top_down(target + [0.0, 0.0, p.pull_lift], yaw, GRIPPER_CLOSED), *lay(target, yaw, z=z)]
    plan = new_plan()
    plan.move_both(l=approaches["l"], r=approaches["r"], limits=FREE_LIMITS)
    plan.move_both(l=grips["l"], r=grips["r"])
    plan.move_both(l=pulls["l"][:1], r=pulls["r"][:1], limits=PULL_LIMITS)
    plan.move_both(l=pulls["l"][1:], r=pulls["r"][1:])
    return plan.trajectory()
