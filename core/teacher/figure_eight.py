"""The scripted figure-eight teacher: four bimanual steps computed from the true rope nodes.

Index letters: n = rope node. Step 0 uses the rope frame (``core.teacher.base.RopeFrame``, metres for
a 1.4 m rope); steps 1-3 are planned relative to the rope's crossings. "The end" is the last node's
end of the rope (``end_inset`` links in, where it is grasped). The working end always *leads* every
move: a gripper holding the rope anywhere else would drag the tail behind it over the knot.

0. ``make_loop``: the left gripper takes the rope at ``apex_fraction`` and the right gripper the end;
   both carry up-left, the left one lays the apex at ``apex_xy`` and keeps *pinning* it there while
   the right one swings the end over the top of the hook, down across the standing part (crossing A,
   end on top) and on down-left to ``tail_xy``. In practice the loop comes out long (~45 links, the
   hook drags standing rope with it) and the tail after A short (~10-14 links): enough for the
   wrap and the thread only because both drag the end a short way (``wrap_reach``,
   ``thread_reach``); a shorter tail is the main failure (the end is pulled back out, see below).
1. ``wrap``: the left gripper lifts the standing part ``wrap_offset`` links before crossing A (away
   from the loop) into a tent; the right gripper drags the end low from the tail side under the tent
   to the loop's side of the standing part (crossing B, end under).
2. ``thread``: the left gripper lifts the loop's bottom (the standing part just after A) into a tent;
   the right gripper carries the end high over the loop's near side into the loop, lowers it and
   drags it low out under the tent (crossings C, end over, and D, end under): four alternating
   crossings, a figure-eight.
3. ``tighten``: both grippers take the ends and pull them ``pull`` apart, slowly, then release.

``check`` verifies the crossing structure after each step (``_loop_crossing``: one crossing, end on
top; ``_wrapped``: A plus B with the end under, B before A on the standing part; then the
figure-eight by its Alexander polynomial). Steps read *layout* crossings (``core.knots.layout``):
a curl of a few links where the end was laid, a fold where the tent was laid back, or the tail
running along the standing part for a few links do not count. Counting them failed 23 of 110 wraps
from 0.2 mm perturbed copies of the weakest demonstration starts, most of them on a wrapped rope
(docs/results/README.md, "How robust the teacher is"). The remaining failures are mostly the
thread: the end catches on the loop's strands and slips out of the gripper.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from core.demos.trajectory import GRIPPER_CLOSED, BimanualTrajectory, GripperName
from core.knots import Crossing, analyze
from core.knots.layout import layout_crossings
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

# The long figure-eight tail is carried at the first recipe's speeds: faster carrying lets the end
# slip out while threading (the nominal tie from a straight rope fails even at 1.5x); free moves,
# gripper fingers and pulls are as fast as the overhand teacher's.
CARRY_LIMITS = MotionLimits(speed=0.15, angular_speed=1.5, opening_speed=0.3)
SWING_LIMITS = MotionLimits(speed=0.2, angular_speed=1.5, opening_speed=0.3)  # swinging the end round


@dataclass(frozen=True)
class FigureEightParams:
    """One figure-eight demonstration's recipe (step 0 in rope-frame metres for a 1.4 m rope; steps 1-3
    in metres and rope links relative to the crossings)."""

    apex_fraction: float = 0.55
    apex_xy: tuple[float, float] = (-0.1, 0.15)
    loop_lift: float = 0.05
    end_inset: int = 2
    swing_lift: float = 0.06
    swing_via: tuple[tuple[float, float], ...] = ((0.1, 0.3), (-0.1, 0.32), (-0.28, 0.18))
    cross_xy: tuple[float, float] = (-0.3, -0.06)
    tail_xy: tuple[float, float] = (-0.45, -0.2)
    wrap_offset: int = 4  # crossing B: this many links before A on the standing part
    wrap_reach: float = 0.1  # the end is dragged from this far on one side of B to this far beyond
    thread_offset: int = 4  # crossing D: this many links after A on the standing part
    thread_reach: float = 0.12
    tent: float = 0.07
    low: float = 0.012
    over: float = 0.08
    pull: float = 0.10
    pull_lift: float = 0.02
    # how the wrap and the thread grasp (generator 5; before it: False and 0, see ``for_generator``)
    grasp_together: bool = True
    curled_end_reach: int = 3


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
        """Ranges around ``NOMINAL`` (apex fraction +-0.01, step-0 targets +-2 cm per axis, wrap offset 3-5
        links, thread offset 4-5, reaches +-1 cm, heights and pull as below). Validated only as a whole:
        the success rate with these samples is what ``benchmarks/teacher_success.py`` reports, not per
        parameter."""
        u = rng.uniform
        n = NOMINAL
        return FigureEightParams(
            apex_fraction=float(n.apex_fraction + u(-0.01, 0.01)),
            apex_xy=_jitter(n.apex_xy, rng, 0.02),
            loop_lift=float(u(0.04, 0.06)),
            swing_lift=float(u(0.05, 0.07)),
            swing_via=tuple(_jitter(xy, rng, 0.02) for xy in n.swing_via),
            cross_xy=_jitter(n.cross_xy, rng, 0.02),
            tail_xy=_jitter(n.tail_xy, rng, 0.02),
            wrap_offset=int(rng.integers(3, 6)),
            wrap_reach=float(u(0.09, 0.11)),
            thread_offset=int(rng.integers(4, 6)),  # 3 links left the end catching on the crowded crossing
            thread_reach=float(u(0.11, 0.13)),
            tent=float(u(0.06, 0.08)),
            low=float(u(0.011, 0.013)),
            over=float(u(0.07, 0.09)),
            pull=float(u(0.08, 0.12)),
        )

    def for_generator(self, params: FigureEightParams, version: int) -> FigureEightParams:
        """Generators before 5 closed the wrap's and the thread's grippers one after the other and grasped
        the end where it lay, curled or not."""
        return params if version >= 5 else dataclasses.replace(params, grasp_together=False, curled_end_reach=0)

    def plan(self, step: int, nodes_n3: np.ndarray, params: FigureEightParams) -> BimanualTrajectory:
        nodes = np.asarray(nodes_n3, float)
        return (make_loop, wrap, thread, tighten)[step](nodes, params)

    def check(self, step: int, nodes_n3: np.ndarray) -> bool:
        """After step 0: one crossing, end on top. After step 1: crossing A as before plus the end under
        the standing part (two crossings, still unknotted). After steps 2 and 3: a figure-eight."""
        if step == 0:
            return _loop_crossing(nodes_n3) is not None
        if step == 1:
            return _wrapped(nodes_n3) is not None
        return analyze(nodes_n3).knot_type == "figure_eight"


# ----------------------------------------------------------------------------------------------
# Reading the rope


def _loop_crossing(nodes_n3: np.ndarray) -> Crossing | None:
    """The single layout crossing (``core.knots.layout``: curls and overlays of a few links do not
    count) of a rope with one loop and its end on top, else None."""
    cs = layout_crossings(nodes_n3)
    if len(cs) == 1 and cs[0].over == cs[0].j:
        return cs[0]
    return None


def _wrapped(nodes_n3: np.ndarray) -> tuple[Crossing, Crossing] | None:
    """(A, B) of a rope after the wrap: two layout crossings, both of the tail with the standing part,
    A with the end on top and B (nearer the end along the tail) with the end below, B before A on the
    standing part; else None."""
    cs = layout_crossings(nodes_n3)
    if len(cs) != 2:
        return None
    a, b = sorted(cs, key=lambda c: c.j)
    if a.over != a.j or b.over != b.i or not b.i < a.i:
        return None
    return a, b


def _normal_towards(nodes: np.ndarray, k: int, target_xy: np.ndarray) -> np.ndarray:
    """Unit horizontal normal (3,) to the rope at node k pointing to the side of ``target_xy``."""
    t = nodes[min(k + 1, len(nodes) - 1), :2] - nodes[max(k - 1, 0), :2]
    t /= max(float(np.linalg.norm(t)), 1e-9)
    nrm = np.array([-t[1], t[0]])
    if float(nrm @ (target_xy - nodes[k, :2])) < 0:
        nrm = -nrm
    return np.array([nrm[0], nrm[1], 0.0])


def _at(p: np.ndarray, z: float) -> np.ndarray:
    return np.array([p[0], p[1], z])


# ----------------------------------------------------------------------------------------------
# Steps


def make_loop(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    nodes = np.asarray(nodes_n3, float)
    f = RopeFrame(nodes)
    z = place_z(FIGURE_EIGHT_ROPE)
    ka = node_at_fraction(nodes, p.apex_fraction)
    ke = len(nodes) - 1 - p.end_inset
    pa, ya = nodes[ka], tangent_yaw(nodes, ka)
    pe, ye = nodes[ke], tangent_yaw(nodes, ke)
    apex = f.to_world(p.apex_xy, p.loop_lift)
    end_carried = pe + (apex - pa)  # the end keeps its offset from the apex
    end_carried[2] = p.loop_lift
    plan = new_plan(CARRY_LIMITS)
    plan.move_both(l=[approach(pa, ya)], r=[approach(pe, ye)], limits=FREE_LIMITS)
    plan.move_both(l=grasp(pa, ya, p.loop_lift), r=grasp(pe, ye, p.loop_lift))
    plan.move_both(l=[top_down(apex, ya, GRIPPER_CLOSED)], r=[top_down(end_carried, ye, GRIPPER_CLOSED)])
    # the left gripper lays the apex down but keeps holding it: a pin, so that the swing does not drag
    # the loop into a sliver
    plan.move("l", [top_down(_at(apex, z), ya, GRIPPER_CLOSED)])
    via = [f.to_world(xy, p.swing_lift) for xy in (*p.swing_via, p.cross_xy, p.tail_xy)]
    plan.move("r", [top_down(v, ye, GRIPPER_CLOSED) for v in via], limits=SWING_LIMITS)
    plan.move("r", lay(via[-1], ye, z=z))
    plan.move("l", lay(apex, ya, z=z))
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()


def _end_node(nodes: np.ndarray, p: FigureEightParams) -> int:
    """Where the end is grasped: ``end_inset`` links in, or up to ``curled_end_reach`` links further while
    that node lies on the rope rather than on the table (a curled end: fingers closing on the fold's top
    link slid off it and caught nothing)."""
    ke = len(nodes) - 1 - p.end_inset
    on_table = 1.5 * FIGURE_EIGHT_ROPE.radius
    for _ in range(p.curled_end_reach):
        if nodes[ke, 2] <= on_table:
            break
        ke -= 1
    return ke


def _drag_under(nodes: np.ndarray, k_tent: int, start_xyz: np.ndarray, exit_xy: np.ndarray,
                p: FigureEightParams, *, via_high: np.ndarray | None = None) -> BimanualTrajectory:
    """The left gripper tents the rope at node ``k_tent`` while the right gripper holds the end, (optionally
    carries it high to ``via_high``), goes low to ``start_xyz`` and drags it low under the tent to
    ``exit_xy``, lays it; the left gripper lays the tent back. With ``grasp_together`` both grippers close
    in the same frame and the tent rises only then: a tent raised first drags the short tail away from
    where the end was planned to be grasped (misgrasps, docs/design.md)."""
    z = place_z(FIGURE_EIGHT_ROPE)
    pt, yt = nodes[k_tent], tangent_yaw(nodes, k_tent)
    ke = _end_node(nodes, p)
    pe, ye = nodes[ke], tangent_yaw(nodes, ke)
    tent = grasp(pt, yt, p.tent)
    end = grasp(pe, ye, p.over if via_high is not None else p.low)
    plan = new_plan(CARRY_LIMITS)
    if p.grasp_together:
        plan.move_both(l=[approach(pt, yt)], r=[approach(pe, ye)], limits=FREE_LIMITS)
        plan.move_both(l=tent[:1], r=end[:1])  # down, open
        plan.move_both(l=tent[1:2], r=end[1:2])  # close together
        plan.move("l", tent[2:])
        path: list[Waypoint] = end[2:]
    else:
        plan.move("l", [approach(pt, yt)], limits=FREE_LIMITS)
        plan.move("l", tent)
        plan.move("r", [approach(pe, ye)], limits=FREE_LIMITS)
        path = list(end)
    if via_high is not None:
        path.append(top_down(_at(via_high, p.over), ye, GRIPPER_CLOSED))
    path += [top_down(_at(start_xyz, p.low), ye, GRIPPER_CLOSED), top_down(_at(exit_xy, p.low), ye, GRIPPER_CLOSED),
             *lay(_at(exit_xy, z), ye, z=z)]
    plan.move("r", path)
    plan.move("l", lay(pt, yt, z=z))
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()


def wrap(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    """Needs the loop of step 0: raises ``StepError`` otherwise."""
    nodes = np.asarray(nodes_n3, float)
    c = _loop_crossing(nodes)
    if c is None:
        raise StepError("wrap needs one loop with the end on top")
    kb = c.i - p.wrap_offset
    if kb < 2:
        raise StepError("the loop's crossing is too close to the rope's start")
    # the end is dragged from the tail's side of the standing part to the other. The side is read
    # from the tail just past A, not from the loop's centre: where the standing part bends before A
    # the loop can lie ahead of node kb rather than beside it, and the drag then ran backwards
    tail_xy = nodes[min(c.j + 3, len(nodes) - 1), :2]
    nrm = -_normal_towards(nodes, kb, tail_xy)
    pb = nodes[kb]
    return _drag_under(nodes, kb, pb - p.wrap_reach * nrm, (pb + p.wrap_reach * nrm)[:2], p)


def thread(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    """Needs the wrapped loop of step 1: raises ``StepError`` otherwise."""
    nodes = np.asarray(nodes_n3, float)
    ab = _wrapped(nodes)
    if ab is None:
        raise StepError("thread needs the loop with the end wrapped under the standing part")
    a, _ = ab
    i, j = a.i, a.j
    if j - i < 8:
        raise StepError(f"the loop (nodes {i}..{j}) is too small to thread")
    kd = i + p.thread_offset
    loop_centre = nodes[i + 1 : j + 1].mean(axis=0)
    nrm = _normal_towards(nodes, kd, loop_centre[:2])
    pd = nodes[kd]
    inside = pd + 0.5 * (loop_centre - pd) * np.array([1.0, 1.0, 0.0])
    return _drag_under(nodes, kd, inside, (pd - p.thread_reach * nrm)[:2], p, via_high=inside)


def tighten(nodes_n3: np.ndarray, p: FigureEightParams = NOMINAL) -> BimanualTrajectory:
    """Both grippers take the ends and pull them ``pull`` apart, away from the knot, slowly."""
    nodes = np.asarray(nodes_n3, float)
    knot_centre = nodes[len(nodes) // 3 :].mean(axis=0)
    kl, kr = p.end_inset, len(nodes) - 1 - p.end_inset
    z = place_z(FIGURE_EIGHT_ROPE)
    grips: dict[GripperName, list[Waypoint]] = {}
    pulls: dict[GripperName, list[Waypoint]] = {}
    approaches: dict[GripperName, list[Waypoint]] = {}
    ends: dict[GripperName, tuple[int, np.ndarray]] = {"l": (kl, nodes[kl] - nodes[kl + 6]),
                                                       "r": (kr, nodes[kr] - knot_centre)}
    for g, (k, d) in ends.items():
        d = np.array([d[0], d[1], 0.0])
        d /= max(float(np.linalg.norm(d)), 1e-9)
        pk, yk = nodes[k], tangent_yaw(nodes, k)
        approaches[g] = [approach(pk, yk)]
        grips[g] = grasp(pk, yk, p.pull_lift)
        target = pk + p.pull * d
        pulls[g] = [top_down(_at(target, pk[2] + p.pull_lift), yk, GRIPPER_CLOSED), *lay(target, yk, z=z)]
    plan = new_plan(CARRY_LIMITS)
    plan.move_both(l=approaches["l"], r=approaches["r"], limits=FREE_LIMITS)
    plan.move_both(l=grips["l"], r=grips["r"])
    plan.move_both(l=pulls["l"][:1], r=pulls["r"][:1], limits=PULL_LIMITS)
    plan.move_both(l=pulls["l"][1:], r=pulls["r"][1:])
    plan.move_both(l=[park("l")], r=[park("r")], limits=FREE_LIMITS)
    return plan.trajectory()
