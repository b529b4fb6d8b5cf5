"""Schemas of the labeling session API (start, current step, simulate, commit, failure, undo, ...).

Arrays travel as nested lists in metres: ``nodes`` (k, 3) rope polyline, ``cloud`` (n, 3) observed
points; replays (t = frame) ``rope`` (t, k, 3), ``grippers`` (t, 2, 4, 4) tool frames of the l and r
grippers, ``opening`` (t, 2) finger gaps, ``time`` (t,) seconds since the start of the segment; a
candidate whose loose knot is the goal has the pull test's frames after the action's (``pull_from``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from db.models import ExecutionStatus
from server.schemas.common import RowId, StepIndex
from server.schemas.executions import ExecutionPublic, ExecutionSummary

PublicSimStatus = Literal["pending", "queued", "running", "done", "error"]
InitialStateFrom = Literal["perturbed", "library_start"]
StartOrder = Literal["random", "agreement", "active"]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ExecutionCreate(_Body):
    task: str = Field(description="Task name, e.g. overhand or figure_eight.", min_length=1, max_length=64)
    seed: int | None = Field(None, ge=0, lt=2**31, description="Seed of the initial state; random if omitted.")
    library: str | None = Field(None, description="Library name; must be the task's loaded library if given.")
    initial_state_from: InitialStateFrom | None = Field(
        None,
        description="perturbed: a library demo's start state perturbed by the benchmark protocol (default "
        "when core.benchmark.tasks provides it); library_start: a library demo's recorded start state, unchanged.",
    )
    start_segment: str | None = Field(
        None, description="Take the start state of this segment (default: a step-0 segment chosen by the seed)."
    )
    order: StartOrder = Field(
        "random",
        description="random: a new start; agreement: a start state another labeller labelled and you have not "
        "(no seed, start_segment or initial_state_from); active: of `pool` random starts (seeds `seed`, `seed`+1, "
        "... if a seed is given), the one where the model is least sure (smallest Q-margin of its two best "
        "actions; costs a perturbation and a cheap registration of the library per pool start).",
    )
    model_id: RowId | None = Field(
        None, description="order=active: the model that scores the pool (default: the newest of the task's library)."
    )
    pool: int | None = Field(None, ge=2, le=32, description="order=active: how many starts are scored (default 8).")


class PoolStart(BaseModel):
    seed: int
    q_margin: float = Field(description="Q of the model's pick minus Q of its runner-up at this start.")


class StartOffer(BaseModel):
    """How a start state was chosen (order agreement or active)."""

    order: StartOrder
    shared_from_execution: int | None = Field(None, description="agreement: the execution whose start this is.")
    labelled_by: list[str] = Field(default_factory=list, description="agreement: who labelled this start already.")
    model_id: int | None = Field(None, description="active: the model that scored the pool.")
    q_margin: float | None = Field(None, description="active: the chosen start's margin, the smallest of the pool.")
    pool: list[PoolStart] = Field(default_factory=list, description="active: every scored start, in seed order.")
    seconds: float | None = Field(None, description="active: time spent drawing and scoring the pool.")


class ExecutionStarted(ExecutionPublic):
    start_offer: StartOffer | None = Field(None, description="How the start was chosen (null: order random).")


class PreparedPublic(BaseModel):
    kind: Literal["start", "step"]
    task: str | None = Field(None, description="Of a prepared start.")
    initial_state_from: InitialStateFrom | None = Field(None, description="Of a prepared start.")
    seed: int | None = Field(None, description="Of a prepared start: the seed the next random start takes.")
    execution_id: int | None = Field(None, description="Of a prepared next step.")
    state_ready: bool
    candidates_ready: int = Field(description="Prepared candidates simulated so far.")
    candidates_total: int


class VersionedBody(_Body):
    expected_version: int | None = Field(
        None, description="The execution version this request was made against; 409 if it changed since."
    )


class SimulateRequest(_Body):
    count: int = Field(10, ge=1, description="Simulate the top `count` candidates by registration cost.")
    segments: list[str] | None = Field(
        None, min_length=1, max_length=1000, description="Simulate these segments instead of the top `count`."
    )


class CommitRequest(VersionedBody):
    step: StepIndex = Field(description="Index of the step the candidate belongs to (the current step).")
    segment: str = Field(min_length=1, max_length=128)
    candidate_id: RowId | None = Field(None, description="Optional: the candidate's id, checked to be of that step.")
    unsure: bool = Field(False, description="Executed without claiming it is the best action: training sets no "
                         "margins at this state (it stays in its execution's Bellman chain).")


class StepRequest(VersionedBody):
    step: StepIndex


class ResampleRequest(VersionedBody):
    seed: int | None = Field(None, ge=0, lt=2**31, description="New seed (default: the current seed + 1).")


class PullPublic(BaseModel):
    """The pull test of a candidate whose loose knot is the goal (``core.sim.pull.PullVerdict``)."""

    goal: str
    passed: bool = Field(description="The knot survived: both ends pulled apart, still the goal under both closures.")
    reason: str | None = Field(description="Why it did not pass (null: it passed).")
    knot_over: str = Field(description="The pulled rope's knot, closed over everything.")
    knot_under: str = Field(description="The pulled rope's knot, closed under everything.")
    pulled_distance_m: float = Field(description="How far the ends were pulled apart while held.")
    distance_m: float = Field(description="How far the test pulls them apart.")
    slipped: bool = Field(description="A gripper lost its end before the pull was complete.")
    flips: int = Field(description="Strand pass-throughs during the pull.")
    failure: str | None = Field(description="The pull's simulation failed (exploded).")


class CandidatePublic(BaseModel):
    id: int
    rank: int
    segment: str
    registration_cost: float
    cost_components: dict[str, float] | None
    status: PublicSimStatus = Field(description="pending: not requested; queued; running; done; error.")
    knot_type: str | None
    n_crossings: int | None
    failure_cause: str | None = Field(description="misgrasp, infeasible, off_table, ... (null: no failure).")
    reaches_goal: bool | None = Field(
        description="Does the simulated outcome tie the task's knot (committing it completes the execution; null: "
        "not simulated): its loose knot is the goal and survives the pull test.")
    judged_by: Literal["pull", "loose"] | None = Field(
        description="pull: the pull test decided reaches_goal; loose: the loose knot alone (a goal knot simulated "
        "before the pull test); null: nothing to test (not simulated, a failure, or the loose knot is not the goal).")
    pull: PullPublic | None = Field(description="The pull test (null: not pulled).")
    error: str | None
    sim_seconds: float | None
    running_seconds: float | None = Field(None, description="How long it has been simulating (null: not running).")
    has_replay: bool
    q_value: float | None = Field(default=None, description="Q of the newest trained model of the task (null: none).")
    model_pick: bool = Field(default=False, description="The newest model's choice at this step.")


class StateView(BaseModel):
    nodes: list[list[float]]
    cloud: list[list[float]]
    knot_type: str
    n_crossings: int


class SimulationProgress(BaseModel):
    n_candidates: int
    pending: int
    queued: int
    running: int
    done: int
    error: int
    workers: int | None = Field(None, description="Simulation processes that run candidates side by side.")
    seconds_per_candidate: float | None = Field(
        None, description="A candidate's simulation time in one process: the mean of this step's finished ones, "
        "else of the server's last simulations (null: none measured yet).")
    remaining_seconds: float | None = Field(
        None, description="Estimated time until the queued and running candidates are done (null: nothing left, "
        "or no time measured yet).")


class CurrentStep(BaseModel):
    execution: ExecutionSummary
    status: ExecutionStatus
    step: int = Field(description="Index of the current (last) step.")
    n_committed: int
    action_limit: int
    actions_left: int
    goal: str
    library: str | None
    state: StateView
    candidates: list[CandidatePublic] = Field(description="Ranked by registration cost (rank 0 first).")
    progress: SimulationProgress


class SimulateResponse(BaseModel):
    step: int
    queued: list[str] = Field(description="Segments newly queued by this request.")
    already: list[str] = Field(description="Segments that were queued, running or done already.")
    progress: SimulationProgress


class Replay(BaseModel):
    execution_id: int
    step: int
    segment: str
    n_frames: int
    pull_from: int | None = Field(None, description="Frames from this index on replay the pull test (null: none).")
    grippers: list[str] = ["l", "r"]
    time: list[float]
    rope: list[list[list[float]]]
    gripper_hmats: list[list[list[list[float]]]]
    opening: list[list[float]]
