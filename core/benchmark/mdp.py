"""The demonstration MDP (docs/design.md §7): state = settled rope, action = a library segment.

A transition registers the segment's start cloud onto the state's cloud (exact TPS-RPM), warps the
segment's gripper trajectory through that registration, executes it in a freshly reset world and
settles. Failure causes: ``cloud_too_small`` (fewer than ``min_cloud_points`` observed, nothing
executed), ``infeasible`` (the warped trajectory leaves the workspace or goes into the table,
nothing executed), ``misgrasp`` (a closing gripper caught no rope), ``off_table`` (the rope fell
off), ``exploded`` (the simulation diverged). The same state and segment give the same outcome in
any process: observation is noise-free and every execution starts from a full world rebuild.

Goal test: ``Outcome.knot`` is the *loose* verdict, the classifier on the settled rope (closed over
the top; the paper's criterion). When it is the goal knot (``MDPParams.goal``; None: either task's
goal, overhand or figure-eight) and nothing failed, the transition runs the pull test
(``core.sim.pull``) in the same world right after the execution: ``Outcome.pulled``. An action
reaches the goal (``Outcome.reached``, what lookahead, the oracle and episodes use) only if the pull
confirms the knot; the next state is the unpulled settled rope either way (the pull is a check, and
the world is reset to that state after it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from core.demos.library import Segment
from core.demos.trajectory import BimanualTrajectory
from core.knots import KnotType, analyze
from core.parallel.executor import checkpoint
from core.registration.registrar import EXACT, RegistrationParams, register
from core.registration.transfer import TransferParams, transfer_trajectory
from core.sim.cloud import observe_rope
from core.sim.params import DEFAULT_GRIPPER, OVERHAND_ROPE, GripperParams, RopeParams
from core.sim.pull import DEFAULT_PULL, PullParams, PullVerdict, pull_test
from core.sim.result import ExecutionResult
from core.sim.state import RopeState

if TYPE_CHECKING:
    from core.sim.world import RopeWorld

FailureCause = Literal["cloud_too_small", "infeasible", "misgrasp", "off_table", "exploded"]
FAILURE_CAUSES: tuple[FailureCause, ...] = ("cloud_too_small", "infeasible", "misgrasp", "off_table", "exploded")
GOAL_KNOTS: tuple[KnotType, ...] = ("overhand", "figure_eight")  # pulled when MDPParams.goal is None


@dataclass(frozen=True)
class MDPParams:
    """How actions are executed. ``gripper``: the robot's grasp (``core.sim.params.GripperParams``).
    ``record_every``: keep every k-th trajectory frame for replay.
    ``goal``: the loose knot that is pull-tested (None: any of ``GOAL_KNOTS``); ``pull``: how (None:
    never, so that no outcome ``reached`` anything)."""

    rope: RopeParams = OVERHAND_ROPE
    gripper: GripperParams = DEFAULT_GRIPPER
    registration: RegistrationParams = EXACT
    # The tool point may dip a few mm into the rope's own thickness, never into the table.
    transfer: TransferParams = field(default_factory=lambda: TransferParams(
        min_tool_z=-0.002, workspace_min=(-0.9, -0.6, -0.01), workspace_max=(0.9, 0.6, 0.6)))
    min_cloud_points: int = 10
    record_every: int = 4
    goal: KnotType | None = None
    pull: PullParams | None = DEFAULT_PULL

    def pulls(self, knot: KnotType) -> bool:
        """Is a settled rope with this loose knot pull-tested?"""
        return self.pull is not None and (knot == self.goal if self.goal is not None else knot in GOAL_KNOTS)


@dataclass(frozen=True, eq=False)
class Outcome:
    """What executing ``action`` from a state gave: ``knot`` is the loose verdict on the settled
    rope, ``pulled`` the pull test's (None: not pulled, because the loose knot is not the goal or
    the action failed). ``wall_seconds`` includes the pull."""

    action: str
    next_state: RopeState
    next_cloud_n3: np.ndarray
    knot: KnotType
    n_crossings: int
    failure: FailureCause | None
    registration_cost: float
    wall_seconds: float
    execution: ExecutionResult | None = None  # None when nothing was executed
    pulled: PullVerdict | None = None

    def reached(self, goal: KnotType) -> bool:
        """Did this action tie ``goal`` without failing, a knot that survives the pull test?"""
        pulled = self.pulled
        return self.loosely_reached(goal) and pulled is not None and pulled.goal == goal and pulled.passed

    def loosely_reached(self, goal: KnotType) -> bool:
        """The paper's criterion: the classifier sees ``goal`` in the settled rope (no pull)."""
        return self.failure is None and self.knot == goal

    def summary(self) -> dict[str, object]:
        """JSON-friendly description (no arrays)."""
        return {"action": self.action, "knot": self.knot, "n_crossings": self.n_crossings,
                "failure": self.failure, "registration_cost": self.registration_cost,
                "wall_seconds": self.wall_seconds, "pulled": None if self.pulled is None else self.pulled.to_dict()}


def observe(state: RopeState, params: MDPParams) -> np.ndarray:
    """The state's noise-free point cloud (n, 3)."""
    return observe_rope(state.position_l3, state.quaternion_l4, link_length=params.rope.link_length,
                        radius=params.rope.radius)


class Transition:
    """Executes actions; keeps one PyBullet world per instance and rebuilds it for every action."""

    def __init__(self, params: MDPParams | None = None) -> None:
        self.params = params or MDPParams()
        self._world: RopeWorld | None = None

    def _get_world(self) -> RopeWorld:
        from core.sim.world import RopeWorld  # pybullet only when something is executed

        if self._world is None:
            self._world = RopeWorld(self.params.rope, gripper=self.params.gripper)
        return self._world

    def world(self) -> RopeWorld:
        """This transition's PyBullet world, built on first use (e.g. to settle a perturbed start in it)."""
        return self._get_world()

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None

    def __enter__(self) -> Transition:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __call__(self, state: RopeState, segment: Segment, *, scene_cloud_n3: np.ndarray | None = None) -> Outcome:
        checkpoint()  # a cancelled serial run (a server job) stops here, not after its whole episode
        t0 = time.perf_counter()
        p = self.params
        cloud = observe(state, p) if scene_cloud_n3 is None else scene_cloud_n3

        def unchanged(failure: FailureCause, cost: float) -> Outcome:
            info = analyze(state.nodes())
            return Outcome(segment.name, state, cloud, info.knot_type, info.n_crossings, failure, cost,
                           time.perf_counter() - t0)

        if len(cloud) < p.min_cloud_points:
            return unchanged("cloud_too_small", float("nan"))
        reg = register(segment.cloud_n3, cloud, params=p.registration, keep_corr=False)
        transferred = transfer_trajectory(segment.trajectory, reg, params=p.transfer)
        if not transferred.feasible:
            return unchanged("infeasible", reg.cost)
        return execute_trajectory(self._get_world(), state, transferred.trajectory, params=p, action=segment.name,
                                  registration_cost=reg.cost, t0=t0)


def execute_trajectory(world: RopeWorld, state: RopeState, traj: BimanualTrajectory, *, params: MDPParams,
                       action: str, registration_cost: float = 0.0, t0: float | None = None) -> Outcome:
    """Execute ``traj`` as given from ``state`` in ``world`` (full rebuild first), settle, classify;
    pull-test a goal knot (``MDPParams.pulls``), then reset ``world`` to the settled state."""
    t0 = time.perf_counter() if t0 is None else t0
    world.reset(state)
    result = world.execute(traj, record_every=params.record_every)
    world.settle()
    next_state = world.state()
    info = analyze(next_state.nodes())
    failure: FailureCause | None = None
    if result.diagnostics.exploded:
        failure = "exploded"
    elif result.diagnostics.left_table or not world.on_table():
        failure = "off_table"
    elif result.misgrasp:
        failure = "misgrasp"
    next_cloud = observe(next_state, params)
    if failure is None and len(next_cloud) < params.min_cloud_points:
        failure = "cloud_too_small"
    pulled = None
    if failure is None and params.pull is not None and params.pulls(info.knot_type):
        pulled = pull_test(world, next_state, goal=info.knot_type, params=params.pull)
        world.reset(next_state)
    return Outcome(action, next_state, next_cloud, info.knot_type, info.n_crossings, failure, registration_cost,
                   time.perf_counter() - t0, result, pulled)


def step(state: RopeState, segment: Segment, *, params: MDPParams | None = None) -> Outcome:
    """One transition in a world made for it (convenient; ``Transition`` reuses its world)."""
    with Transition(params) as transition:
        return transition(state, segment)
