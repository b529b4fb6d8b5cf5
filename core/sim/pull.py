"""The pull test: is a knot the classifier sees in a settled rope a real knot? Pull on both ends.

Index letters: n = rope node, l = capsule, g = gripper (0 = "l" holds the first end, 1 = "r" the
last), t = trajectory frame.

``core.knots`` closes the rope virtually (an arc from the last end up, over everything and down to
the first end); some "knots" exist only through that closure: a tail lying inside a loop, a
tangle. The test does what a person does to check: hold both ends, pull them apart, look again.

1. Grasp each end ``end_inset`` links in (the tool point on node ``end_inset`` from that end, fingers
   across the rope there), attaching only capsules of the end region (the ``2 end_inset`` capsules
   nearest the end; ``RopeWorld.execute(grasp_only=...)``), never a strand the end lies on.
2. Raise both ``lift`` (default 0: held at their own height), pull them apart ``distance`` in total
   (each end ``distance / 2``) horizontally along the line through the two grasp points, away from
   each other (``direction="ends_line"``; ``"outward"``: each along its end's own outward
   direction, from node ``2 end_inset`` to the end). The line pulls the knot straight; an end's own
   direction may point back into the knot (a tail in a loop) and drag it along. If the grasp points
   are closer than ``MIN_ENDS_GAP``, the line is the difference of the ends' outward directions
   (across them if they are parallel), so the ends still move apart.
3. Open where the pull ended and settle (``RopeWorld.settle``). Lowering a raised end instead would
   press it into whatever lies under it by then (measured: a 6 mm overlap with the rope's own tail).
4. Classify the settled rope with both closures, over and under everything (``core.knots``): a tied
   knot with free ends is the goal knot under both, a closure artefact is not.

Why no lift by default: an end raised above the strands and pulled across them *is* the closing arc
over the top, made physical, so a raised pull ties exactly the knots the loose classifier imagines.
A tail lying in a loop whose end is pulled out across the loop's far side comes out knotted: of 17
replayed nearest-neighbour successes, the 3 whose closure under everything sees no knot pass with a
2 cm (or 1 cm, two of them even 3 mm) lift and fail when the ends are dragged at their height,
while all tied demonstrations, tails in loops and tangles of the tests get the same verdict either
way (benchmarks/pull_rejudge.py prints both). An end lying on a strand stays above it: it is held at
its height.

The grip: the robot's 0.6 N per gripper (``GripperParams``) slips before a tied overhand knot is
pulled 20 cm, because the knot tightens and holds (measured on 16 demonstration knots: all slip,
after 13-19 cm). The pull therefore grips with ``grip_force`` (2 N: a gripper of the test, not the
robot's; 1.2 N still slips in 5 of 16) and runs the contact-mode solver with more iterations
(``contact_solver_iterations``), so that the firmer pull does not press strands into each other
(largest capsule overlap 2.8 mm with 2 N and 30 iterations, 3.8 mm with the world's 15). The
verdict counts over/under flips of touching strands between recorded frames
(``core.sim.passthrough``; the tests check every physics step) and reports the largest overlap
(``Diagnostics.max_penetration``). If a gripper still loses its end before the pull is complete,
the verdict says so (``slipped``, ``pulled_distance``) and does not pass: an incomplete pull proves
nothing about the knot (a tangle that jams holds like a knot).

Everything is deterministic: the pull is a trajectory executed from a full world rebuild of the
given state (``RopeWorld.execute``), so the verdict is a function of (state, goal, parameters).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN, BimanualTrajectory
from core.knots import KnotType, analyze
from core.sim.motions import MotionLimits, MotionPlan, top_down
from core.sim.params import GripperParams
from core.sim.passthrough import crossing_flips
from core.sim.state import RopeState

if TYPE_CHECKING:
    from core.sim.world import RopeWorld, StepObserver

PullDirection = Literal["ends_line", "outward"]
PullFailure = Literal["exploded"]
MIN_ENDS_GAP = 0.02  # m: grasp points closer than this define no line to pull along


@dataclass(frozen=True)
class PullParams:
    """How the pull test pulls (see the module docstring). Lengths in metres, forces in newtons.

    ``lift``: how far the ends are raised before the pull (0: held at their height). ``speed``: peak
    tool speed (each move eases in and out). ``grip_force``: each gripper's
    force limit during the pull, ``slip_distance``: how far a held capsule may lag before it slips
    out (as in ``GripperParams``). ``contact_margin``: strands whose axes are closer than
    2 r + margin count as touching for the pass-through check.
    """

    end_inset: int = 2
    lift: float = 0.0
    distance: float = 0.20
    direction: PullDirection = "ends_line"
    speed: float = 0.1
    grip_force: float = 2.0
    slip_distance: float = 0.02
    contact_solver_iterations: int = 30
    contact_margin: float = 0.003

    def __post_init__(self) -> None:
        if self.lift < 0:
            raise ValueError(f"lift must be >= 0, got {self.lift}")
        if self.end_inset < 1:
            raise ValueError(f"end_inset must be >= 1, got {self.end_inset}")
        for name in ("distance", "speed", "grip_force", "slip_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.direction not in ("ends_line", "outward"):
            raise ValueError(f"direction must be 'ends_line' or 'outward', got {self.direction!r}")
        if self.contact_solver_iterations < 1:
            raise ValueError(f"contact_solver_iterations must be >= 1, got {self.contact_solver_iterations}")
        if self.contact_margin < 0:
            raise ValueError(f"contact_margin must be >= 0, got {self.contact_margin}")

    @property
    def gripper(self) -> GripperParams:
        return GripperParams(max_force=self.grip_force, slip_distance=self.slip_distance)


DEFAULT_PULL = PullParams()


@dataclass(frozen=True)
class PullVerdict:
    """What the pull test found for goal knot ``goal``.

    ``knot_over``/``knot_under``: the settled pulled rope classified with the closure over/under
    everything. ``pulled_distance``: how far the two grippers travelled apart along the pull while
    still holding their ends (``distance`` when nothing slipped). ``slipped``: a gripper lost its end
    before the pull was complete. ``flips``: over/under flips of touching strands between recorded
    frames (a strand passed through another), ``max_penetration``: largest capsule overlap (m).
    ``failure``: the pull itself failed (the simulation exploded). ``left_table``: the pulled rope
    hangs over the table's edge (pulling a knot near the edge does that; the knot is judged anyway).
    ``n_crossings``: crossings of the pulled rope. ``wall_seconds``: the pull's cost.
    """

    goal: KnotType
    knot_over: KnotType
    knot_under: KnotType
    pulled_distance: float
    distance: float
    slipped: bool
    flips: int
    max_penetration: float
    failure: PullFailure | None
    n_crossings: int
    left_table: bool = False
    wall_seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return self.reason is None

    @property
    def reason(self) -> str | None:
        """Why the pull did not confirm the knot (None: it did)."""
        if self.failure is not None:
            return self.failure
        if self.slipped:
            return f"slipped after {100 * self.pulled_distance:.0f} of {100 * self.distance:.0f} cm"
        if self.flips:
            return f"{self.flips} strand pass-throughs"
        if self.knot_over != self.goal or self.knot_under != self.goal:
            return f"pulled: {self.knot_over} (closed over), {self.knot_under} (closed under)"
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly, with ``passed`` and ``reason``."""
        return {**asdict(self), "passed": self.passed, "reason": self.reason}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PullVerdict:
        return cls(goal=d["goal"], knot_over=d["knot_over"], knot_under=d["knot_under"],
                   pulled_distance=float(d["pulled_distance"]), distance=float(d["distance"]),
                   slipped=bool(d["slipped"]), flips=int(d["flips"]), max_penetration=float(d["max_penetration"]),
                   failure=d.get("failure"), n_crossings=int(d["n_crossings"]),
                   left_table=bool(d.get("left_table", False)), wall_seconds=float(d.get("wall_seconds", 0.0)))


@dataclass(frozen=True)
class PullPlan:
    """The pull trajectory and what is needed to judge it: the capsules each gripper may hold, the
    horizontal unit pull direction of each gripper ``u_g2`` and the trajectory frames ``pull_t0``,
    ``pull_t1`` when the pull apart starts and ends."""

    trajectory: BimanualTrajectory
    grasp_only: tuple[tuple[int, ...], tuple[int, ...]]
    u_g2: np.ndarray
    pull_t0: int
    pull_t1: int


def _unit(v_2: np.ndarray) -> np.ndarray | None:
    norm = float(np.linalg.norm(v_2))
    return v_2 / norm if norm > 1e-9 else None


def plan_pull(nodes_n3: np.ndarray, *, params: PullParams = DEFAULT_PULL) -> PullPlan:
    """The pull trajectory for a rope lying as ``nodes_n3`` (N, 3) (pure numpy)."""
    x_n3 = np.asarray(nodes_n3, float)
    n_links = len(x_n3) - 1
    k = params.end_inset
    if x_n3.ndim != 2 or x_n3.shape[1] != 3 or n_links < 4 * k + 1:
        raise ValueError(f"nodes must be (N, 3) with N > 4 end_inset + 1 = {4 * k + 1}, got {x_n3.shape}")
    grasp_g = (k, n_links - k)
    grip_g3 = x_n3[list(grasp_g)]
    x_axis = np.array([1.0, 0.0])
    out_l = _unit(x_n3[0, :2] - x_n3[2 * k, :2])
    out_r = _unit(x_n3[-1, :2] - x_n3[-1 - 2 * k, :2])
    out_l = -x_axis if out_l is None else out_l
    out_r = x_axis if out_r is None else out_r
    gap_2 = grip_g3[1, :2] - grip_g3[0, :2]
    if params.direction == "outward":
        u_g2 = np.stack([out_l, out_r])
    else:
        u = _unit(gap_2) if float(np.linalg.norm(gap_2)) >= MIN_ENDS_GAP else _unit(out_r - out_l)
        if u is None:  # ends side by side, pointing the same way: apart across them
            u = np.array([-out_r[1], out_r[0]])
            u = -u if float(u @ gap_2) < 0.0 else u
        u_g2 = np.stack([-u, u])
    # fingers across the rope at the grasp node: tool x along the rope there
    yaw_g = []
    for n in grasp_g:
        d = x_n3[n + 1, :2] - x_n3[n - 1, :2]
        yaw_g.append(float(np.arctan2(d[1], d[0])) if _unit(d) is not None else 0.0)
    up = np.array([0.0, 0.0, params.lift])
    limits = MotionLimits(speed=params.speed, angular_speed=4.5, opening_speed=0.6)
    start = [top_down(grip_g3[g], yaw_g[g], GRIPPER_CLOSED) for g in range(2)]
    plan = MotionPlan(start[0], start[1], limits)
    plan.move_both(l=[top_down(grip_g3[0] + up, yaw_g[0], GRIPPER_CLOSED)],
                   r=[top_down(grip_g3[1] + up, yaw_g[1], GRIPPER_CLOSED)])
    pull_t0 = plan.n_frames - 1
    far_g3 = grip_g3 + up + 0.5 * params.distance * np.concatenate([u_g2, np.zeros((2, 1))], axis=1)
    plan.move_both(l=[top_down(far_g3[0], yaw_g[0], GRIPPER_CLOSED)], r=[top_down(far_g3[1], yaw_g[1], GRIPPER_CLOSED)])
    pull_t1 = plan.n_frames - 1
    # Let go where the pull ended: lowering a held end presses it into whatever lies under it by
    # then (measured: 6 mm overlap with the rope's own tail); from ``lift`` it just drops.
    plan.move_both(l=[top_down(far_g3[0], yaw_g[0], GRIPPER_OPEN)], r=[top_down(far_g3[1], yaw_g[1], GRIPPER_OPEN)])
    region = (tuple(range(2 * k)), tuple(range(n_links - 2 * k, n_links)))
    return PullPlan(plan.trajectory(), region, u_g2, pull_t0, pull_t1)


def pull_test(world: RopeWorld, state: RopeState, *, goal: KnotType, params: PullParams = DEFAULT_PULL,
              on_step: StepObserver | None = None) -> PullVerdict:
    """Pull ``state``'s ends apart in ``world`` (rebuilt from ``state``; left in the pulled, settled
    state) and judge whether the ``goal`` knot survives (see the module docstring). ``on_step``:
    observes every physics step of the pull (e.g. ``core.sim.passthrough.PassThroughMonitor``)."""
    t0 = time.perf_counter()
    world.reset(state)
    plan = plan_pull(state.nodes(), params=params)
    result = world.execute(plan.trajectory, record_every=1, gripper=params.gripper, grasp_only=plan.grasp_only,
                           contact_solver_iterations=params.contact_solver_iterations, on_step=on_step)
    world.settle()
    nodes = world.nodes()
    # how far each gripper pulled while it still held its end
    hmat_gt44 = np.stack([plan.trajectory.l.hmat_t44, plan.trajectory.r.hmat_t44])
    held = {e.gripper: len(e.capsules) for e in result.grasps}
    lost_at = {}  # frame at which a gripper's last held capsule slipped out
    for g_name in ("l", "r"):
        slips = sorted(s.frame for s in result.slips if s.gripper == g_name)
        if len(slips) >= held.get(g_name, 0):
            lost_at[g_name] = slips[-1] if slips else 0
    pulled = 0.0
    slipped = False
    for g, g_name in enumerate(("l", "r")):
        end_t = min(lost_at.get(g_name, plan.pull_t1), plan.pull_t1)
        if end_t < plan.pull_t1:
            slipped = True
        end_t = max(end_t, plan.pull_t0)
        travel = hmat_gt44[g, end_t, :3, 3] - hmat_gt44[g, plan.pull_t0, :3, 3]
        pulled += float(travel[:2] @ plan.u_g2[g])
    contact = 2.0 * world.rope.radius + params.contact_margin
    frames = result.nodes_fn3  # every trajectory frame of the pull (the settling after it is not held)
    flips = sum(len(crossing_flips(a, b, contact_distance=contact))
                for a, b in zip(frames[:-1], frames[1:], strict=True))
    d = result.diagnostics
    failure: PullFailure | None = "exploded" if d.exploded else None
    over, under = analyze(nodes), analyze(nodes, closure="under")
    return PullVerdict(goal=goal, knot_over=over.knot_type, knot_under=under.knot_type, pulled_distance=pulled,
                       distance=params.distance, slipped=slipped, flips=flips, max_penetration=d.max_penetration,
                       failure=failure, n_crossings=over.n_crossings,
                       left_table=d.left_table or not world.on_table(), wall_seconds=time.perf_counter() - t0)
