"""A scripted overhand knot: four bimanual motions computed from the rope's nodes (no pybullet).

Index letters: n = rope node. A fixed four-step recipe for tests (the tiny library and the pull test);
the real, parametrised teacher is ``core.teacher.overhand``. Each step is a function
``nodes_n3 -> BimanualTrajectory``; execute it, settle, take the nodes again for the next step.
Coordinates are in the *rope frame*: origin at the middle node,
x from the first towards the last node (projected on the table), y to its left; the recipe was
designed for a roughly straight rope of ~1.4 m (overhand rope) and scales with the rope length.

1. ``apex``: the left gripper takes the rope at 5/7 of its length and carries it to
   (0.1, 0.2) m, bending the right part of the rope into an upright hook.
2. ``cross``: the right gripper takes the right end and swings it around over the top of the hook,
   down across the standing part to (-0.15, -0.12) m: a loop whose crossing has the end on top.
3. ``thread``: the left gripper lifts the first half of the loop (a quarter of the way round) into a
   tent; the right gripper drags the end low under it into the loop, lifts it over the second half of
   the loop and lays it outside. Three alternating crossings: an overhand knot.
4. ``tighten``: both grippers take the two ends and pull them apart slowly (until the rope slips
   out of a gripper at ``GripperParams.max_force``).

Measured with the default parameters: 20 of 20 starts tied an overhand knot that survived the
tightening (straight rope rotated by up to 0.3 rad, shifted up to 5 cm and bent sideways by up to
3 cm); worst penetration 1.9 mm, worst joint gap 2.7 mm; ~14,000 physics steps, ~17 s CPU per tie.
"""

from __future__ import annotations

import numpy as np

from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN, BimanualTrajectory, GripperName
from core.knots import find_crossings
from core.sim.motions import MotionLimits, MotionPlan, Waypoint, park, top_down

FREE_LIMITS = MotionLimits(speed=0.6)  # moving without rope
CARRY_LIMITS = MotionLimits(speed=0.15)  # carrying rope
PULL_LIMITS = MotionLimits(speed=0.05)  # tightening
PLACE_Z = 0.006  # tool height when laying rope down (about the rope's centre line)


class RopeFrame:
    """The rope frame of a polyline (see module docstring): world <-> rope-frame xy."""

    def __init__(self, nodes_n3: np.ndarray) -> None:
        nodes = np.asarray(nodes_n3, float)
        self.origin = nodes[len(nodes) // 2, :2].copy()
        d = nodes[-1, :2] - nodes[0, :2]
        self.angle = float(np.arctan2(d[1], d[0]))
        c, s = np.cos(self.angle), np.sin(self.angle)
        self.rot = np.array([[c, -s], [s, c]])
        self.scale = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum()) / 1.4

    def to_world(self, xy: tuple[float, float], z: float) -> np.ndarray:
        p = self.origin + self.rot @ (self.scale * np.asarray(xy, float))
        return np.array([p[0], p[1], z])

    def yaw(self, local_yaw: float) -> float:
        return self.angle + local_yaw


def tangent_yaw(nodes_n3: np.ndarray, k: int) -> float:
    """World yaw of the rope's direction at node k."""
    a = nodes_n3[max(k - 1, 0)]
    b = nodes_n3[min(k + 1, len(nodes_n3) - 1)]
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def _grasp(p: np.ndarray, yaw: float, lift: float) -> list[Waypoint]:
    return [
        top_down(p, yaw, GRIPPER_OPEN),
        top_down(p, yaw, GRIPPER_CLOSED, dwell=5),
        top_down(p + [0.0, 0.0, lift], yaw, GRIPPER_CLOSED),
    ]


def _lay(p: np.ndarray, yaw: float) -> list[Waypoint]:
    q = np.array([p[0], p[1], PLACE_Z])
    return [
        top_down(q, yaw, GRIPPER_CLOSED),
        top_down(q, yaw, GRIPPER_OPEN, dwell=5),
        top_down(q + [0.0, 0.0, 0.08], yaw, GRIPPER_OPEN),
    ]


def _pick_and_carry(plan: MotionPlan, g: GripperName, p: np.ndarray, yaw: float, via_xyz: list[np.ndarray],
                    lift: float) -> None:
    plan.move(g, [top_down(p + [0.0, 0.0, 0.05], yaw)], limits=FREE_LIMITS)
    plan.move(g, _grasp(p, yaw, lift))
    plan.move(g, [top_down(v, yaw, GRIPPER_CLOSED) for v in via_xyz[:-1]])
    plan.move(g, [top_down(via_xyz[-1], yaw, GRIPPER_CLOSED), *_lay(via_xyz[-1], yaw)])
    plan.move(g, [park(g)], limits=FREE_LIMITS)


def apex(nodes_n3: np.ndarray) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    f = RopeFrame(nodes)
    k = round(5 * (len(nodes) - 1) / 7)
    lift = 0.05
    plan = MotionPlan(park("l"), park("r"), CARRY_LIMITS)
    _pick_and_carry(plan, "l", nodes[k], tangent_yaw(nodes, k), [f.to_world((0.1, 0.2), lift)], lift)
    return plan.trajectory()


def cross(nodes_n3: np.ndarray) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    f = RopeFrame(nodes)
    k = len(nodes) - 3
    lift = 0.06
    via = [f.to_world(xy, lift) for xy in ((0.3, 0.35), (0.0, 0.38), (-0.2, 0.15), (-0.15, -0.12))]
    plan = MotionPlan(park("l"), park("r"), CARRY_LIMITS)
    _pick_and_carry(plan, "r", nodes[k], tangent_yaw(nodes, k), via, lift)
    return plan.trajectory()


def thread(nodes_n3: np.ndarray, *, tent: float = 0.07, low: float = 0.012) -> BimanualTrajectory:
    """Needs a loop: raises ValueError if the rope does not cross itself."""
    nodes = np.asarray(nodes_n3, float)
    crossings = find_crossings(nodes)
    if not crossings:
        raise ValueError("thread needs a loop, the rope does not cross itself")
    c = min(crossings, key=lambda c: c.j - c.i)  # the innermost loop
    i, j = c.i, c.j
    centre = nodes[i + 1 : j + 1].mean(axis=0)
    centre[2] = low
    a, b = i + (j - i) // 4, i + 3 * (j - i) // 4
    pa, pb = nodes[a], nodes[b]
    ya = tangent_yaw(nodes, a)
    k = len(nodes) - 3
    pt, yt = nodes[k], tangent_yaw(nodes, k)
    outside_a = pa + 0.6 * (pa - centre)
    outside_a[2] = low
    outside_b = pb + 0.6 * (pb - centre)
    plan = MotionPlan(park("l"), park("r"), CARRY_LIMITS)
    plan.move("l", [top_down(pa + [0.0, 0.0, 0.05], ya)], limits=FREE_LIMITS)
    plan.move("l", _grasp(pa, ya, tent))
    plan.move("r", [top_down(pt + [0.0, 0.0, 0.05], yt)], limits=FREE_LIMITS)
    plan.move("r", [*_grasp(pt, yt, low), top_down(outside_a, yt, GRIPPER_CLOSED),
                    top_down(centre, yt, GRIPPER_CLOSED), top_down(centre + [0.0, 0.0, 0.08], yt, GRIPPER_CLOSED),
                    top_down([outside_b[0], outside_b[1], 0.08], yt, GRIPPER_CLOSED), *_lay(outside_b, yt)])
    plan.move("l", _lay(pa, ya))
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()


def tighten(nodes_n3: np.ndarray, *, pull: float = 0.15) -> BimanualTrajectory:
    """Both grippers take the ends (two links in) and pull them ``pull`` metres apart, away from the
    knot, slowly, then release."""
    nodes = np.asarray(nodes_n3, float)
    knot_centre = nodes[len(nodes) // 4 :].mean(axis=0)
    kl, kr = 2, len(nodes) - 3
    ends: dict[GripperName, tuple[int, np.ndarray]] = {
        "l": (kl, nodes[kl] - nodes[kl + 6]),
        "r": (kr, nodes[kr] - knot_centre),
    }
    grips: dict[GripperName, list[Waypoint]] = {}
    pulls: dict[GripperName, list[Waypoint]] = {}
    approach: dict[GripperName, list[Waypoint]] = {}
    for g, (k, d) in ends.items():
        d = np.array([d[0], d[1], 0.0])
        d /= np.linalg.norm(d)
        p, yaw = nodes[k], tangent_yaw(nodes, k)
        approach[g] = [top_down(p + [0.0, 0.0, 0.05], yaw)]
        grips[g] = _grasp(p, yaw, 0.02)
        pulls[g] = [top_down(p + pull * d + [0.0, 0.0, 0.02], yaw, GRIPPER_CLOSED)]
        pulls[g].extend(_lay(p + pull * d, yaw))
    plan = MotionPlan(park("l"), park("r"), CARRY_LIMITS)
    plan.move_both(l=approach["l"], r=approach["r"], limits=FREE_LIMITS)
    plan.move_both(l=grips["l"], r=grips["r"])
    plan.move_both(l=pulls["l"][:1], r=pulls["r"][:1], limits=PULL_LIMITS)
    plan.move_both(l=pulls["l"][1:], r=pulls["r"][1:])
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()


OVERHAND_STEPS = (apex, cross, thread, tighten)
