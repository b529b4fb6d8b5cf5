"""What the labeling pages read: an execution's current step with its ranked candidates (and the
newest model's Q-values for them), candidate and execution summaries, a candidate's replay frames.

Does a candidate tie the knot (``judgement``)? As in benchmark episodes (``Outcome.reached``): its
loose knot is the goal and the pull test confirms it (``Candidate.pull_verdict``). A row simulated
before the pull test existed has no verdict: its goal loose knot counts, marked ``judged_by:
"loose"``.

Reads only; a missing execution, step or replay raises ``server.labeling.errors`` (404 / 409).
"""

from __future__ import annotations

import datetime as dt
import heapq
import logging
from collections import Counter
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, defer, joinedload

from core.knots import analyze
from core.sim.pull import PullVerdict
from core.sim.state import RopeState
from db.base import utcnow
from db.models import Candidate, CandidateStatus, Execution, Step
from server.labeling.errors import Conflict, NotFound
from server.labeling.model_scores import StepScores
from server.labeling.task_info import TaskInfo, task_info

if TYPE_CHECKING:
    from server.labeling.context import LabelingContext

log = logging.getLogger(__name__)

JudgedBy = Literal["pull", "loose"]

# Candidate columns a listing leaves in the database (replays are large; has_replay says if there is one).
UNSIMULATED_ARRAYS = (
    Candidate.outcome_state, Candidate.replay_rope, Candidate.replay_grippers, Candidate.replay_opening,
    Candidate.replay_time,
)


def goal_of(session: Session, candidate: Candidate) -> str | None:
    task = session.scalar(select(Execution.task).join(Step).where(Step.id == candidate.step_id))
    try:
        return task_info(task).goal if task else None
    except KeyError:
        return None


def public_status(candidate: Candidate) -> str:
    if candidate.sim_status == CandidateStatus.PENDING and candidate.requested_at is not None:
        return "queued"
    return candidate.sim_status.value


def judgement(candidate: Candidate, goal: str | None) -> tuple[bool | None, JudgedBy | None]:
    """Does the simulated candidate tie ``goal`` (None: not simulated yet), and what decided it:
    ``"pull"`` the pull test's verdict, ``"loose"`` the loose knot alone (a goal knot simulated
    before the pull test), None nothing to test (a failure, or the loose knot is not the goal)."""
    if candidate.sim_status != CandidateStatus.DONE:
        return None, None
    if candidate.failure_cause is not None or goal is None or candidate.knot_type != goal:
        return False, None
    if candidate.pull_verdict is None:
        return True, "loose"
    verdict = PullVerdict.from_dict(candidate.pull_verdict)
    return verdict.goal == goal and verdict.passed, "pull"


def ties(candidate: Candidate, goal: str | None) -> bool:
    """Committing this candidate completes the execution."""
    return bool(judgement(candidate, goal)[0])


def pull_public(verdict: dict[str, Any] | None) -> dict[str, Any] | None:
    """The pull test's verdict as the API shows it (lengths in metres)."""
    if verdict is None:
        return None
    v = PullVerdict.from_dict(verdict)
    return {"goal": v.goal, "passed": v.passed, "reason": v.reason, "knot_over": v.knot_over,
            "knot_under": v.knot_under, "pulled_distance_m": v.pulled_distance, "distance_m": v.distance,
            "slipped": v.slipped, "flips": v.flips, "failure": v.failure}


def candidate_public(candidate: Candidate, goal: str | None, *, has_replay: bool = False) -> dict[str, Any]:
    reaches, judged_by = judgement(candidate, goal)
    return {
        "id": candidate.id,
        "step_id": candidate.step_id,
        "rank": candidate.rank,
        "segment": candidate.segment_name,
        "registration_cost": candidate.registration_cost,
        "cost_components": candidate.cost_components,
        "status": public_status(candidate),
        "knot_type": candidate.knot_type,
        "n_crossings": candidate.n_crossings,
        "failure_cause": candidate.failure_cause,
        "reaches_goal": reaches,
        "judged_by": judged_by,
        "pull": pull_public(candidate.pull_verdict) if candidate.sim_status == CandidateStatus.DONE else None,
        "error": candidate.error,
        "sim_seconds": candidate.sim_seconds,
        "running_seconds": running_seconds(candidate),
        "has_replay": has_replay,
    }


def running_seconds(candidate: Candidate) -> float | None:
    """How long a running candidate has been simulating (its row changes when a worker takes it)."""
    if candidate.sim_status != CandidateStatus.RUNNING or candidate.updated_at is None:
        return None
    since = candidate.updated_at
    since = since if since.tzinfo is not None else since.replace(tzinfo=dt.UTC)
    return max((utcnow() - since).total_seconds(), 0.0)


def remaining_seconds(per_candidate: float, running_s: list[float], n_queued: int, workers: int) -> float:
    """When the last of the running and queued candidates should be done: the running ones finish
    ``per_candidate`` after they started, each queued one takes the first worker free."""
    free_at = sorted([max(per_candidate - s, 0.0) for s in running_s] + [0.0] * max(workers - len(running_s), 0))
    for _ in range(n_queued):
        heapq.heapreplace(free_at, free_at[0] + per_candidate)
    return max(free_at) if running_s or n_queued else 0.0


def progress_estimate(candidates: list[Candidate], ctx: LabelingContext) -> dict[str, Any]:
    """``progress`` with the simulation time per candidate and what is left (``SimulationProgress``)."""
    counts = progress(candidates)
    done = [c.sim_seconds for c in candidates if c.sim_status == CandidateStatus.DONE and c.sim_seconds]
    per = float(np.mean(done)) if done else ctx.simulator.seconds_per_candidate()
    workers = max(int(ctx.simulator.workers), 1)
    running = [running_seconds(c) or 0.0 for c in candidates if c.sim_status == CandidateStatus.RUNNING]
    left = None if per is None or not (running or counts["queued"]) else \
        round(remaining_seconds(per, running, counts["queued"], workers), 1)
    return {**counts, "workers": workers, "seconds_per_candidate": None if per is None else round(per, 2),
            "remaining_seconds": left}


def execution_summary(execution: Execution, n_steps: int, n_committed: int) -> dict[str, Any]:
    return {
        "id": execution.id,
        "task": execution.task,
        "seed": execution.seed,
        "status": execution.status,
        "source": execution.source,
        "step_limit": execution.step_limit,
        "labeler": execution.labeler.name if execution.labeler is not None else None,
        "library": execution.library.name if execution.library is not None else None,
        "n_steps": n_steps,
        "n_committed": n_committed,
        "knot_type": execution.knot_type,
        "failure_cause": execution.failure_cause,
        "version": execution.version,
        "created_at": execution.created_at,
        "updated_at": execution.updated_at,
        "finished_at": execution.finished_at,
    }


def progress(candidates: list[Candidate]) -> dict[str, int]:
    counts = Counter(public_status(c) for c in candidates)
    return {"n_candidates": len(candidates), **{k: counts.get(k, 0) for k in
                                                ("pending", "queued", "running", "done", "error")}}


def load_execution(session: Session, execution_id: int) -> Execution:
    execution = session.get(
        Execution, execution_id,
        options=[joinedload(Execution.labeler), joinedload(Execution.library), defer(Execution.initial_state)],
    )
    if execution is None:
        raise NotFound(f"execution {execution_id} not found")
    return execution


def steps_of(session: Session, execution_id: int) -> list[Step]:
    return list(session.scalars(select(Step).where(Step.execution_id == execution_id).order_by(Step.index)))


def candidates_with_replay(session: Session, step_id: int) -> list[tuple[Candidate, bool]]:
    """The step's candidates in rank order, each with whether it has a replay (the replay arrays stay
    in the database)."""
    rows = session.execute(
        select(Candidate, Candidate.replay_rope.is_not(None))
        .where(Candidate.step_id == step_id)
        .options(*[defer(c) for c in UNSIMULATED_ARRAYS])
        .order_by(Candidate.rank)
    ).all()
    return [(candidate, bool(has_replay)) for candidate, has_replay in rows]


def candidates_of(session: Session, step_id: int) -> list[Candidate]:
    return [candidate for candidate, _ in candidates_with_replay(session, step_id)]


def task_info_of(execution: Execution) -> TaskInfo:
    try:
        return task_info(execution.task)
    except KeyError:
        raise Conflict(f"execution {execution.id} is of unknown task {execution.task!r}") from None


def step_scores(session: Session, ctx: LabelingContext, execution: Execution, step: Step) -> StepScores | None:
    """The newest model's Q-values for the step's candidates (None without a model for its library)."""
    lib = ctx.libraries.by_row_id(execution.library_id)
    if lib is None or step.cloud_xyz is None or len(step.cloud_xyz) < 4:
        return None
    try:
        return ctx.scorer.scores(session, task=execution.task, library=lib, step_id=step.id, cloud_n3=step.cloud_xyz)
    except (ValueError, KeyError) as error:  # a model this library cannot rebuild: label on without scores
        log.warning("cannot score step %d with the newest %s model: %s", step.id, execution.task, error)
        return None


def _with_scores(views: list[dict[str, Any]], scores: StepScores | None) -> list[dict[str, Any]]:
    for view in views:
        view["q_value"] = None if scores is None else scores.q_by_segment.get(view["segment"])
        view["model_pick"] = scores is not None and scores.pick == view["segment"]
    return views


def current_view(session: Session, ctx: LabelingContext, execution_id: int) -> dict[str, Any]:
    """The current (last) step of an execution, as ``GET /executions/{id}/current`` returns it."""
    execution = load_execution(session, execution_id)
    steps = steps_of(session, execution_id)
    if not steps:
        raise Conflict(f"execution {execution_id} has no steps")
    step = steps[-1]
    info = task_info_of(execution)
    candidates = candidates_with_replay(session, step.id)
    n_committed = sum(1 for s in steps if s.action is not None)
    rope = RopeState.from_array(step.state, link_length=info.rope.link_length)
    nodes = rope.nodes()
    analysis = analyze(nodes)
    return {
        "execution": execution_summary(execution, len(steps), n_committed),
        "status": execution.status,
        "step": step.index,
        "n_committed": n_committed,
        "action_limit": execution.step_limit,
        "actions_left": max(execution.step_limit - n_committed, 0),
        "goal": info.goal,
        "library": execution.library.name if execution.library is not None else None,
        "state": {
            "nodes": nodes.tolist(),
            "cloud": np.asarray(step.cloud_xyz).tolist(),
            "knot_type": analysis.knot_type,
            "n_crossings": analysis.n_crossings,
        },
        "candidates": _with_scores([candidate_public(c, info.goal, has_replay=r) for c, r in candidates],
                                   step_scores(session, ctx, execution, step)),
        "progress": progress_estimate([c for c, _ in candidates], ctx),
    }


def replay(session: Session, execution_id: int, step_index: int, segment: str) -> dict[str, Any]:
    """A simulated candidate's replay frames: rope nodes, gripper poses and openings, frame times."""
    load_execution(session, execution_id)
    step_id = session.scalar(select(Step.id).where(Step.execution_id == execution_id, Step.index == step_index))
    if step_id is None:
        raise NotFound(f"execution {execution_id} has no step {step_index}")
    candidate = session.scalar(select(Candidate).where(Candidate.step_id == step_id,
                                                       Candidate.segment_name == segment))
    if candidate is None:
        raise NotFound(f"step {step_index} of execution {execution_id} has no candidate {segment!r}")
    if candidate.replay_rope is None or candidate.replay_grippers is None:
        why = ("was not executed (" + (candidate.failure_cause or "no motion") + ")"
               if candidate.sim_status == CandidateStatus.DONE else f"is {public_status(candidate)}")
        raise Conflict(f"candidate {segment} of step {step_index} has no replay: it {why}")
    rope = np.asarray(candidate.replay_rope, np.float64)
    n = rope.shape[0]
    times = candidate.replay_time if candidate.replay_time is not None else np.arange(n) / 15.0
    opening = candidate.replay_opening if candidate.replay_opening is not None else np.zeros((n, 2))
    pull_from = candidate.pull_replay_from
    return {
        "execution_id": execution_id, "step": step_index, "segment": segment, "n_frames": n,
        "pull_from": pull_from if pull_from is not None and 0 < pull_from < n else None,
        "time": np.asarray(times, np.float64).round(4).tolist(),
        "rope": rope.round(5).tolist(),
        "gripper_hmats": np.asarray(candidate.replay_grippers, np.float64).round(5).tolist(),
        "opening": np.asarray(opening, np.float64).round(5).tolist(),
    }
