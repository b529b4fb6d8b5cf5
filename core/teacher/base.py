"""The scripted-teacher interface and the helpers knot scripts share (pure numpy; execution lazily
imports the simulator).

Index letters: n = rope node, t = trajectory frame, l = rope link.

A *knot script* ties one knot in ``n_steps`` steps. Each step is one demonstration segment: a
``BimanualTrajectory`` computed by ``plan(step, nodes_n3, params)`` from the *true* rope polyline at
the start of that step (never from the observed cloud). Because a step is planned from whatever rope
it is given, a script can restart any step from any state -- that is how recovery demonstrations are
made. ``params`` is the script's own frozen dataclass drawn by ``sample_params(rng)``: the
per-demonstration variation (grasp points, loop size, heights, pull distance, ...) that makes
demonstrations differ in robustness, which is what the action-selection problem is about.

Steps are numbered from 0 (segment ``demo{K}-seg{NN}`` holds step NN). ``run_script`` executes a
script step by step in a ``RopeWorld`` exactly as ``core.benchmark.mdp.Transition`` executes a library segment
(trajectory rounded to float32 as it is stored, rebuild, execute, settle), so a recorded outcome is
what a replay of the stored segment gives.

Scripts are registered in ``core.teacher.SCRIPT_MODULES``: ``core.teacher.overhand.OverhandScript``
and ``core.teacher.figure_eight.FigureEightScript``, each constructible without arguments.

Rope frame (``RopeFrame``): origin at the middle node, x from the first towards the last node
(projected on the table), y to its left; recipe coordinates are given for a 1.4 m rope and scale with
the rope's length.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from core.benchmark.mdp import MDPParams, Outcome, execute_trajectory, observe
from core.demos.library import stored
from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN, BimanualTrajectory, GripperTrajectory
from core.knots import KnotType, analyze
from core.sim.motions import MotionLimits, MotionPlan, Waypoint, park, top_down
from core.sim.params import RopeParams
from core.sim.state import RopeState

if TYPE_CHECKING:
    from core.sim.world import RopeWorld

# Motion speeds. Simulation time is what every transition, oracle label and evaluation pays for, so
# the teacher moves as fast as its success rate allows: 3x the first recipe (0.6 / 0.15 / 0.05 m/s)
# ties as many overhand knots from perturbed starts (96/100, was 95/100) with a third of the frames.
FREE_LIMITS = MotionLimits(speed=1.8, angular_speed=4.5, opening_speed=0.3)  # moving without rope
CARRY_LIMITS = MotionLimits(speed=0.45, angular_speed=4.5, opening_speed=0.3)  # carrying rope
PULL_LIMITS = MotionLimits(speed=0.15, angular_speed=4.5, opening_speed=0.3)  # tightening
APPROACH = 0.05  # height above a grasp point from which the open gripper descends
REFERENCE_LENGTH = 1.4  # rope length (m) recipe coordinates are written for


class StepError(ValueError):
    """A step cannot be planned from this rope (e.g. "thread" needs a loop and there is none)."""


# ----------------------------------------------------------------------------------------------
# The interface


class KnotScript(abc.ABC):
    """A parametrised scripted teacher for one knot. Subclasses set ``task``, ``goal``, ``n_steps``,
    ``step_names`` and ``rope`` and implement ``sample_params``, ``default_params`` and ``plan``."""

    task: str
    goal: KnotType
    n_steps: int
    step_names: tuple[str, ...]
    rope: RopeParams

    @abc.abstractmethod
    def default_params(self) -> Any:
        """The recipe's nominal parameters (a frozen dataclass)."""

    @abc.abstractmethod
    def sample_params(self, rng: np.random.Generator) -> Any:
        """Parameters of one demonstration, randomly varied around the nominal recipe."""

    @abc.abstractmethod
    def plan(self, step: int, nodes_n3: np.ndarray, params: Any) -> BimanualTrajectory:
        """Trajectory of step ``step`` (0-based) from the rope polyline ``nodes_n3`` (N, 3). Pure
        (no simulator); raises ``StepError`` if the step cannot be planned from this rope."""

    def for_generator(self, params: Any, version: int) -> Any:
        """``params`` as library generator ``version`` (``core.teacher.library.GENERATOR_VERSION``) ran the
        recipe, for regenerating an older library's demonstrations (default: unchanged)."""
        return params

    def check(self, step: int, nodes_n3: np.ndarray) -> bool:
        """Is the rope after step ``step`` in the condition the next step needs? The default accepts
        anything except after the last step, where the goal knot must be tied."""
        if step == self.n_steps - 1:
            return analyze(nodes_n3).knot_type == self.goal
        return True

    def plan_checked(self, step: int, nodes_n3: np.ndarray, params: Any) -> BimanualTrajectory:
        if not 0 <= step < self.n_steps:
            raise ValueError(f"{self.task} has steps 0..{self.n_steps - 1}, got {step}")
        nodes = np.asarray(nodes_n3, float)
        if nodes.ndim != 2 or nodes.shape[1] != 3 or len(nodes) < 4:
            raise ValueError(f"nodes_n3 must have shape (N >= 4, 3), got {nodes.shape}")
        return self.plan(step, nodes, params)


def params_dict(params: Any) -> dict[str, Any]:
    """JSON-friendly dict of a params dataclass (for provenance)."""
    return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in dataclasses.asdict(params).items()}


# ----------------------------------------------------------------------------------------------
# Execution


@dataclass(frozen=True, eq=False)
class StepRecord:
    """One executed step: ``start_state``/``cloud_n3`` at its start, the ``trajectory`` executed (as
    stored: float32-rounded) and its ``outcome`` (``outcome.next_state`` is the settled result)."""

    step: int
    start_state: RopeState
    cloud_n3: np.ndarray
    trajectory: BimanualTrajectory
    outcome: Outcome
    check_passed: bool


@dataclass(frozen=True, eq=False)
class ScriptRun:
    """Steps executed by ``run_script``; ``error`` says why it stopped early (None if it ran all)."""

    records: list[StepRecord]
    success: bool
    error: str | None

    @property
    def final_knot(self) -> KnotType | None:
        return self.records[-1].outcome.knot if self.records else None


def as_stored(traj: BimanualTrajectory) -> BimanualTrajectory:
    """``traj`` rounded the way a library file stores it (float32)."""
    return BimanualTrajectory(
        GripperTrajectory(stored(traj.l.hmat_t44), stored(traj.l.opening_t)),
        GripperTrajectory(stored(traj.r.hmat_t44), stored(traj.r.opening_t)),
    )


def execute(world: RopeWorld, state: RopeState, traj: BimanualTrajectory, *, params: MDPParams,
            action: str = "teacher") -> Outcome:
    """Execute ``traj`` from ``state`` like ``core.benchmark.mdp.Transition`` does after registration.
    ``traj`` is used as given: round it with ``as_stored``."""
    return execute_trajectory(world, state, traj, params=params, action=action)


def run_script(script: KnotScript, params: Any, state: RopeState, world: RopeWorld, *,
               mdp: MDPParams | None = None, first_step: int = 0, stop_on_failed_check: bool = True) -> ScriptRun:
    """Execute steps ``first_step..n_steps-1`` of ``script`` from ``state``, each planned from the
    true rope at its start. Stops at a planning error, an execution failure or (by default) a failed
    ``check``. ``success``: all steps ran without failure and the goal knot is tied at the end."""
    mdp = mdp or MDPParams(rope=script.rope)
    records: list[StepRecord] = []
    cur = state
    for step in range(first_step, script.n_steps):
        try:
            traj = as_stored(script.plan_checked(step, cur.nodes(), params))
        except StepError as error:
            return ScriptRun(records, False, f"step {step}: plan: {error}")
        cloud = observe(cur, mdp)
        out = execute(world, cur, traj, params=mdp, action=f"{script.task}-step{step}")
        ok = out.failure is None and script.check(step, out.next_state.nodes())
        records.append(StepRecord(step, cur, cloud, traj, out, ok))
        if out.failure is not None:
            return ScriptRun(records, False, f"step {step}: {out.failure}")
        if not ok and stop_on_failed_check:
            why = f"step {step}: check failed (knot {out.knot}, {out.n_crossings} crossings)"
            return ScriptRun(records, False, why)
        cur = out.next_state
    last = records[-1].outcome if records else None
    success = last is not None and last.failure is None and last.knot == script.goal
    return ScriptRun(records, success, None if success else f"end: knot {last.knot if last else None}")


# ----------------------------------------------------------------------------------------------
# Geometry helpers


class RopeFrame:
    """The rope frame of a polyline (see module docstring): rope-frame xy -> world."""

    def __init__(self, nodes_n3: np.ndarray, *, reference_length: float = REFERENCE_LENGTH) -> None:
        nodes = np.asarray(nodes_n3, float)
        self.origin = nodes[len(nodes) // 2, :2].copy()
        d = nodes[-1, :2] - nodes[0, :2]
        self.angle = float(np.arctan2(d[1], d[0]))
        c, s = np.cos(self.angle), np.sin(self.angle)
        self.rot = np.array([[c, -s], [s, c]])
        self.scale = rope_length(nodes) / reference_length

    def to_world(self, xy: Sequence[float] | np.ndarray, z: float) -> np.ndarray:
        p = self.origin + self.rot @ (self.scale * np.asarray(xy, float))
        return np.array([p[0], p[1], z])

    def to_local(self, xyz: np.ndarray) -> np.ndarray:
        """World point(s) (..., 3 or 2) -> rope-frame xy (..., 2), in reference-length units."""
        q = np.asarray(xyz, float)[..., :2] - self.origin
        return (q @ self.rot) / self.scale

    def yaw(self, local_yaw: float) -> float:
        return self.angle + local_yaw


def rope_length(nodes_n3: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(np.asarray(nodes_n3, float), axis=0), axis=1).sum())


def arc_lengths(nodes_n3: np.ndarray) -> np.ndarray:
    """(N,) arc length from the first node to each node."""
    seg = np.linalg.norm(np.diff(np.asarray(nodes_n3, float), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def node_at_fraction(nodes_n3: np.ndarray, fraction: float) -> int:
    """Index of the node nearest to ``fraction`` (0..1) of the rope's length from its first node."""
    s = arc_lengths(nodes_n3)
    return int(np.argmin(np.abs(s - fraction * s[-1])))


def tangent_yaw(nodes_n3: np.ndarray, k: int) -> float:
    """World yaw of the rope's direction at node k."""
    a = nodes_n3[max(k - 1, 0)]
    b = nodes_n3[min(k + 1, len(nodes_n3) - 1)]
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def place_z(rope: RopeParams) -> float:
    """Tool height when laying rope down: about the rope's centre line, 1 mm above it."""
    return rope.radius + 0.001


def grasp(p: np.ndarray, yaw: float, lift: float) -> list[Waypoint]:
    """Descend open onto ``p``, close, rise ``lift`` above it (the approach above is separate)."""
    p = np.asarray(p, float)
    return [
        top_down(p, yaw, GRIPPER_OPEN),
        top_down(p, yaw, GRIPPER_CLOSED, dwell=5),
        top_down(p + [0.0, 0.0, lift], yaw, GRIPPER_CLOSED),
    ]


def lay(p: np.ndarray, yaw: float, *, z: float, retreat: float = 0.08) -> list[Waypoint]:
    """Lower the held rope to height ``z`` at ``p``'s xy, open, retreat upwards."""
    q = np.array([p[0], p[1], z])
    return [
        top_down(q, yaw, GRIPPER_CLOSED),
        top_down(q, yaw, GRIPPER_OPEN, dwell=5),
        top_down(q + [0.0, 0.0, retreat], yaw, GRIPPER_OPEN),
    ]


def approach(p: np.ndarray, yaw: float, height: float = APPROACH) -> Waypoint:
    """The open gripper ``height`` above ``p``."""
    return top_down(np.asarray(p, float) + [0.0, 0.0, height], yaw)


def new_plan(limits: MotionLimits = CARRY_LIMITS) -> MotionPlan:
    """A plan with both grippers parked (every step starts and ends there); ``limits`` for moves
    that do not name their own."""
    return MotionPlan(park("l"), park("r"), limits)
