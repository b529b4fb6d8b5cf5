"""The labeling actions. Each function is one transaction: it checks everything first, then writes;
any error (an ``HTTPException`` with a clear message) leaves the database unchanged.

Lifecycle of an execution (status in brackets):

    start [in_progress] -> step 0 (state, cloud, every library segment ranked by cheap registration)
    simulate: queue the top candidates; workers fill in outcomes
    commit(step, segment): the candidate must be of the current step and simulated without error
        and without a failure cause (a failing outcome is not an action an expert would take: mark
        the state as a failure instead) -> next step from the candidate's outcome state;
        outcome is the task's goal knot -> [complete]; action limit used up -> [failed]
    failure(step): the expert judges the knot cannot be tied from here -> failure_states row, [failed]
    skip -> [abandoned];  resample: new initial state (only at step 0, nothing committed)
    undo: reverses the last of: commit, failure mark, skip (reopens the execution)

Concurrency: every write bumps ``Execution.version`` first (SQLAlchemy's version counter), so of two
requests made against the same version only one succeeds; the other gets 409. ``expected_version``
lets a page say which version it saw.
"""

from __future__ import annotations

import logging
import secrets
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi import HTTPException, status
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, defer, joinedload, sessionmaker
from sqlalchemy.orm.exc import StaleDataError

from core.benchmark.mdp import observe
from core.knots import analyze
from core.sim.state import RopeState
from db.base import utcnow
from db.models import (
    Candidate,
    CandidateStatus,
    Execution,
    ExecutionSource,
    ExecutionStatus,
    FailureState,
    Labeler,
    Step,
)
from server.jobs.retrain import on_execution_completed
from server.labeling import sim_worker
from server.labeling.events import EventBroker
from server.labeling.libraries import LibraryRegistry, LoadedLibrary, component_dict
from server.labeling.model_scores import ModelScorer, StepScores
from server.labeling.prepared import PreparedStep, Preparer, start_key, step_key
from server.labeling.simulator import SimulationService, result_values, state_digest
from server.labeling.tasks import TaskInfo, known_tasks, perturbation_available, task_info
from server.settings import Settings

log = logging.getLogger(__name__)

_UNSIMULATED_ARRAYS = (
    Candidate.outcome_state, Candidate.replay_rope, Candidate.replay_grippers, Candidate.replay_opening,
    Candidate.replay_time,
)


@dataclass
class LabelingContext:
    """Everything the labeling actions use; lives on ``app.state.labeling``."""

    settings: Settings
    session_factory: sessionmaker[Session]
    libraries: LibraryRegistry
    simulator: SimulationService
    broker: EventBroker
    viewer: Any = None  # server.viewer.bridge.ViewerBridge, if running
    preparer: Preparer | None = None  # next starts and next steps, prepared in idle worker time
    scorer: ModelScorer = field(default_factory=ModelScorer)

    def changed(self, execution_id: int) -> None:
        """After a committed change of an execution: tell its pages and viewers; what was prepared
        for its old current step goes, and its new one may be prepared at once."""
        if self.preparer is not None:
            self.preparer.discard(step_key(execution_id))
        self.broker.publish(execution_id, "execution", {"execution_id": execution_id})
        if self.viewer is not None:
            self.viewer.execution_changed(execution_id)
        prepare_likely_next_step(self, execution_id)

    def candidate_changed(self, execution_id: int, candidate_id: int) -> None:
        with self.session_factory() as session:
            candidate = session.get(Candidate, candidate_id, options=[defer(c) for c in _UNSIMULATED_ARRAYS])
            if candidate is None:
                return
            goal = _goal_of(session, candidate)
            has_replay = session.scalar(select(Candidate.replay_rope.is_not(None)).where(Candidate.id == candidate_id))
            payload = candidate_public(candidate, goal, has_replay=bool(has_replay))
        self.broker.publish(execution_id, "candidate", payload)
        if payload["status"] in ("done", "error"):
            prepare_likely_next_step(self, execution_id)


def _error(code: int, detail: str) -> HTTPException:
    return HTTPException(code, detail)


def _goal_of(session: Session, candidate: Candidate) -> str | None:
    task = session.scalar(select(Execution.task).join(Step).where(Step.id == candidate.step_id))
    try:
        return task_info(task).goal if task else None
    except KeyError:
        return None


# ------------------------------------------------------------------------------------------------
# views


def public_status(candidate: Candidate) -> str:
    if candidate.sim_status == CandidateStatus.PENDING and candidate.requested_at is not None:
        return "queued"
    return candidate.sim_status.value


def candidate_public(candidate: Candidate, goal: str | None, *, has_replay: bool = False) -> dict[str, Any]:
    done = candidate.sim_status == CandidateStatus.DONE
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
        "reaches_goal": (candidate.failure_cause is None and candidate.knot_type == goal) if done else None,
        "error": candidate.error,
        "sim_seconds": candidate.sim_seconds,
        "has_replay": has_replay,
    }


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


def _load_execution(session: Session, execution_id: int) -> Execution:
    execution = session.get(
        Execution, execution_id,
        options=[joinedload(Execution.labeler), joinedload(Execution.library), defer(Execution.initial_state)],
    )
    if execution is None:
        raise _error(status.HTTP_404_NOT_FOUND, f"execution {execution_id} not found")
    return execution


def _steps(session: Session, execution_id: int) -> list[Step]:
    return list(session.scalars(select(Step).where(Step.execution_id == execution_id).order_by(Step.index)))


def _candidates(session: Session, step_id: int) -> list[Candidate]:
    # Replay arrays stay in the database; has_replay needs to know only whether there is one.
    rows = session.execute(
        select(Candidate, Candidate.replay_rope.is_not(None))
        .where(Candidate.step_id == step_id)
        .options(*[defer(c) for c in _UNSIMULATED_ARRAYS])
        .order_by(Candidate.rank)
    ).all()
    out = []
    for candidate, has_replay in rows:
        candidate.__dict__["_has_replay"] = bool(has_replay)
        out.append(candidate)
    return out


def _candidate_view(candidate: Candidate, goal: str) -> dict[str, Any]:
    return candidate_public(candidate, goal, has_replay=bool(candidate.__dict__.get("_has_replay", False)))


def current_view(session: Session, ctx: LabelingContext, execution_id: int) -> dict[str, Any]:
    execution = _load_execution(session, execution_id)
    steps = _steps(session, execution_id)
    if not steps:
        raise _error(status.HTTP_409_CONFLICT, f"execution {execution_id} has no steps")
    step = steps[-1]
    info = _task_info_or_default(execution)
    candidates = _candidates(session, step.id)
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
        "candidates": _with_scores([_candidate_view(c, info.goal) for c in candidates],
                                   _step_scores(session, ctx, execution, step)),
        "progress": progress(candidates),
    }


def _step_scores(session: Session, ctx: LabelingContext, execution: Execution, step: Step) -> StepScores | None:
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


def _task_info_or_default(execution: Execution) -> TaskInfo:
    try:
        return task_info(execution.task)
    except KeyError:
        raise _error(status.HTTP_409_CONFLICT,
                     f"execution {execution.id} is of unknown task {execution.task!r}") from None


# ------------------------------------------------------------------------------------------------
# actions


def _library_for(ctx: LabelingContext, execution: Execution) -> LoadedLibrary:
    lib = ctx.libraries.by_row_id(execution.library_id)
    if lib is None:
        name = execution.library.name if execution.library is not None else "?"
        raise _error(
            status.HTTP_409_CONFLICT,
            f"execution {execution.id} was labelled against library {name}, which this server has not loaded",
        )
    return lib


def _prepare_step(state_l13: np.ndarray, info: TaskInfo, lib: LoadedLibrary | None
                  ) -> tuple[np.ndarray, np.ndarray, list[Candidate]]:
    """A step's state, observed cloud and (if ``lib``) every library segment ranked against it."""
    state = np.asarray(state_l13, np.float64)
    rope = RopeState.from_array(state, link_length=info.rope.link_length)
    cloud = observe(rope, info.mdp)
    candidates: list[Candidate] = []
    if lib is not None and len(cloud) >= 4:  # else nothing to register against: mark it a failure
        ranked = lib.rank(cloud)
        candidates = [
            Candidate(rank=rank, segment_name=name, registration_cost=float(cost),
                      cost_components=component_dict(components), sim_status=CandidateStatus.PENDING)
            for rank, (name, cost, components) in enumerate(zip(ranked.segment_names, ranked.costs,
                                                                 ranked.components, strict=True))
        ]
    return state, cloud, candidates


def start_execution(session: Session, ctx: LabelingContext, body: Any, labeler: Labeler) -> int:
    try:
        info = task_info(body.task)
    except KeyError as error:
        raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT, str(error.args[0])) from None
    try:
        lib = ctx.libraries.get(body.task)
    except LookupError as error:
        raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT, str(error)) from None
    if body.library is not None and body.library != lib.name:
        raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                     f"library {body.library!r} is not loaded for task {body.task!r}; this server has {lib.name!r}")
    mode = body.initial_state_from or ("perturbed" if perturbation_available() else "library_start")
    random_start = body.seed is None and body.start_segment is None
    key = start_key(body.task, mode, lib.row_id)
    prepared = ctx.preparer.take(key) if random_start and ctx.preparer is not None else None
    if prepared is not None:
        assert prepared.seed is not None and prepared.state is not None
        seed, state, cloud, candidates = prepared.seed, prepared.state, prepared.cloud, prepared.candidates
    else:
        seed = body.seed if body.seed is not None else secrets.randbelow(2**31)
        state = _initial_state(ctx, lib, info, seed=seed, mode=mode, start_segment=body.start_segment)
        state, cloud, candidates = _prepare_step(state, info, lib)
    execution = Execution(task=body.task, seed=seed, library_id=lib.row_id, initial_state=state,
                          status=ExecutionStatus.IN_PROGRESS, source=ExecutionSource.HUMAN,
                          step_limit=info.max_actions, labeler_id=labeler.id)
    step = Step(index=0, state=state, cloud_xyz=cloud, candidates=candidates)
    execution.steps = [step]
    if prepared is not None:
        _fill_in_prepared(candidates, prepared)
    session.add(execution)
    session.commit()
    if prepared is not None:
        _adopt_running(ctx, step, lib, info, prepared)
    _auto_simulate(session, ctx, execution, step, lib, info)
    if random_start and ctx.preparer is not None:
        next_seed = secrets.randbelow(2**31)
        ctx.preparer.prepare(key, lib, info, lambda: _prepare_step(_initial_state(
            ctx, lib, info, seed=next_seed, mode=mode, start_segment=None, in_background=True), info, lib),
            seed=next_seed)
    prepare_likely_next_step(ctx, execution.id)  # its candidates may all be simulated already
    return execution.id


def prepare_likely_next_step(ctx: LabelingContext, execution_id: int) -> None:
    """Once the requested candidates of an execution's current step are simulated, prepare the step
    after the commit the expert most likely makes: the model's pick among the candidates that end
    in neither a failure nor the knot, or without a model the best-ranked of them. Nothing if a
    candidate ties the knot (committing it ends the execution) or the next commit uses up the limit."""
    if ctx.preparer is None:
        return
    with ctx.session_factory() as session:
        execution = session.get(Execution, execution_id, options=[defer(Execution.initial_state)])
        lib = ctx.libraries.by_row_id(execution.library_id) if execution is not None else None
        if (execution is None or lib is None or execution.status != ExecutionStatus.IN_PROGRESS
                or execution.task not in known_tasks()):
            return
        info = task_info(execution.task)
        steps = _steps(session, execution_id)
        if sum(1 for s in steps if s.action is not None) + 1 >= execution.step_limit:
            return
        requested = [c for c in _candidates(session, steps[-1].id) if c.requested_at is not None]
        if not requested or any(c.sim_status in (CandidateStatus.PENDING, CandidateStatus.RUNNING) for c in requested):
            return
        done = [c for c in requested if c.sim_status == CandidateStatus.DONE]
        if any(c.knot_type == info.goal for c in done):
            return
        progressing = [c for c in done if c.failure_cause is None]
        if not progressing:
            return
        scores = _step_scores(session, ctx, execution, steps[-1])
        guess = (max(progressing, key=lambda c: (scores.q_by_segment.get(c.segment_name, -np.inf), -c.rank))
                 if scores is not None else progressing[0])
        outcome = np.asarray(session.scalar(select(Candidate.outcome_state).where(Candidate.id == guess.id)))
    ctx.preparer.prepare(step_key(execution_id), lib, info, lambda: _prepare_step(outcome, info, lib),
                         source=state_digest(outcome))


def _fill_in_prepared(candidates: list[Candidate], prepared: PreparedStep) -> None:
    now = utcnow()
    finished = prepared.finished()
    for candidate in candidates:
        out = finished.get(candidate.segment_name)
        if out is not None:
            for column, value in result_values(out).items():
                setattr(candidate, column, value)
            candidate.requested_at = now


def _adopt_running(ctx: LabelingContext, step: Step, lib: LoadedLibrary, info: TaskInfo,
                   prepared: PreparedStep) -> None:
    """Prepared simulations still running finish into the new step's candidates."""
    seq = ctx.simulator.next_request_seq()
    for candidate in step.candidates:
        future = prepared.simulations.get(candidate.segment_name)
        if candidate.sim_status != CandidateStatus.PENDING or future is None or future.cancelled():
            continue
        segment = lib.library[candidate.segment_name]
        request = ctx.simulator.make_request(candidate=candidate, step=step, segment=segment, mdp=info.mdp,
                                             request_seq=seq)
        if ctx.simulator.adopt(request, future):
            ctx.broker.publish(step.execution_id, "candidate", candidate_public(candidate, info.goal))


def _initial_state(ctx: LabelingContext, lib: LoadedLibrary, info: TaskInfo, *, seed: int, mode: str,
                   start_segment: str | None, in_background: bool = False) -> np.ndarray:
    if start_segment is not None:
        try:
            segment = lib.library[start_segment]
        except KeyError:
            raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                         f"library {lib.name} has no segment {start_segment!r}") from None
    else:
        starts = [s for s in lib.library if s.step == 0 and s.kind == "demo"] or [s for s in lib.library
                                                                                   if s.step == 0]
        if not starts:
            raise _error(status.HTTP_409_CONFLICT, f"library {lib.name} has no step-0 segment to start from")
        segment = starts[int(np.random.default_rng(seed).integers(len(starts)))]
    state = np.asarray(segment.rope_state_l13, np.float64)
    if mode == "perturbed":
        if not perturbation_available():
            raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                         "perturbed initial states need core.benchmark.tasks.perturb, which this installation lacks; "
                         "use initial_state_from='library_start'")
        if in_background:  # preparing a start: only in worker time that candidates leave idle
            state = ctx.simulator.run_in_background(sim_worker.perturbed_start, info.mdp, state, seed).result()
        else:
            state = ctx.simulator.call(sim_worker.perturbed_start, info.mdp, state, seed)
    return state


def _auto_simulate(session: Session, ctx: LabelingContext, execution: Execution, step: Step,
                   lib: LoadedLibrary, info: TaskInfo) -> None:
    if ctx.settings.auto_simulate > 0 and step.candidates:
        request_simulations(session, ctx, execution, step, lib, info,
                            count=ctx.settings.auto_simulate, segments=None)


def _current_step(session: Session, execution: Execution, step_index: int, *, action: str) -> Step:
    steps = _steps(session, execution.id)
    by_index = {s.index: s for s in steps}
    if step_index not in by_index:
        raise _error(status.HTTP_404_NOT_FOUND, f"execution {execution.id} has no step {step_index}")
    current = steps[-1]
    if step_index != current.index:
        raise _error(status.HTTP_409_CONFLICT,
                     f"cannot {action} step {step_index}: it is not the current step of execution "
                     f"{execution.id} (the current step is {current.index}); reload")
    return current


def _require_open(execution: Execution, action: str) -> None:
    if execution.status != ExecutionStatus.IN_PROGRESS:
        raise _error(status.HTTP_409_CONFLICT,
                     f"cannot {action}: execution {execution.id} is {execution.status.value}")


def _check_version(execution: Execution, expected: int | None) -> None:
    if expected is not None and expected != execution.version:
        raise _error(status.HTTP_409_CONFLICT,
                     f"execution {execution.id} is at version {execution.version}, not {expected}: it was changed "
                     "meanwhile (another tab?); reload")


def _bump(session: Session, execution: Execution) -> None:
    """Claim the execution: UPDATE ... WHERE version = seen (StaleDataError -> 409 if someone else won)."""
    execution.updated_at = utcnow()
    try:
        session.flush()
    except StaleDataError:
        session.rollback()
        raise _error(status.HTTP_409_CONFLICT,
                     f"execution {execution.id} was changed by another request at the same time; reload") from None


def simulate(session: Session, ctx: LabelingContext, execution_id: int, step_index: int, body: Any) -> dict[str, Any]:
    execution = _load_execution(session, execution_id)
    _require_open(execution, "simulate")
    step = _current_step(session, execution, step_index, action="simulate candidates of")
    lib = _library_for(ctx, execution)
    if body.segments is None and body.count > len(lib.library):
        raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                     f"count must be between 1 and {len(lib.library)} (the library's size), got {body.count}")
    info = _task_info_or_default(execution)
    queued, already = request_simulations(session, ctx, execution, step, lib, info,
                                          count=body.count, segments=body.segments)
    candidates = _candidates(session, step.id)
    return {"step": step.index, "queued": queued, "already": already, "progress": progress(candidates)}


def request_simulations(session: Session, ctx: LabelingContext, execution: Execution, step: Step,
                        lib: LoadedLibrary, info: TaskInfo, *, count: int,
                        segments: list[str] | None) -> tuple[list[str], list[str]]:
    candidates = list(session.scalars(
        select(Candidate).where(Candidate.step_id == step.id)
        .options(*[defer(c) for c in _UNSIMULATED_ARRAYS]).order_by(Candidate.rank)))
    if segments is not None:
        by_name = {c.segment_name: c for c in candidates}
        unknown = [name for name in segments if name not in by_name]
        if unknown:
            raise _error(status.HTTP_404_NOT_FOUND,
                         f"step {step.index} of execution {execution.id} has no candidates {unknown}")
        chosen = [by_name[name] for name in dict.fromkeys(segments)]
    else:
        chosen = candidates[:count]
    now = utcnow()
    sha = state_digest(step.state)
    to_queue, already = [], []
    for candidate in chosen:
        if candidate.sim_status == CandidateStatus.ERROR:  # maybe transient (a worker died): retry
            candidate.sim_status = CandidateStatus.PENDING
            candidate.error = None
        if candidate.sim_status == CandidateStatus.PENDING:
            if candidate.requested_at is None:
                candidate.requested_at = now
                to_queue.append(candidate)
            elif not ctx.simulator.is_known(candidate.id, sha):
                to_queue.append(candidate)  # requested before a restart: queue again
            else:
                already.append(candidate.segment_name)
        else:
            already.append(candidate.segment_name)
    session.commit()
    seq = ctx.simulator.next_request_seq()
    ctx.simulator.submit(
        ctx.simulator.make_request(candidate=c, step=step, segment=lib.library[c.segment_name], mdp=info.mdp,
                                   request_seq=seq)
        for c in to_queue
    )
    for candidate in to_queue:
        ctx.broker.publish(execution.id, "candidate", candidate_public(candidate, info.goal))
    return [c.segment_name for c in to_queue], already


def commit(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> None:
    execution = _load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    if execution.status != ExecutionStatus.IN_PROGRESS:
        raise _error(status.HTTP_409_CONFLICT,
                     f"cannot commit: execution {execution.id} is {execution.status.value} (already decided)")
    step = _current_step(session, execution, body.step, action="commit to")
    if step.action is not None:
        raise _error(status.HTTP_409_CONFLICT, f"step {step.index} was already committed ({step.action})")
    lib = _library_for(ctx, execution)
    info = _task_info_or_default(execution)
    if body.segment not in lib.library.names:
        raise _error(status.HTTP_404_NOT_FOUND, f"library {lib.name} has no segment {body.segment!r}")
    candidate = session.scalar(select(Candidate).where(Candidate.step_id == step.id,
                                                       Candidate.segment_name == body.segment))
    if body.candidate_id is not None:
        named = session.get(Candidate, body.candidate_id, options=[defer(c) for c in _UNSIMULATED_ARRAYS])
        if named is None:
            raise _error(status.HTTP_404_NOT_FOUND, f"candidate {body.candidate_id} not found")
        if candidate is None or named.id != candidate.id:
            where = session.execute(select(Step.execution_id, Step.index).where(Step.id == named.step_id)).one()
            raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                         f"candidate {named.id} ({named.segment_name}) belongs to step {where[1]} of execution "
                         f"{where[0]}, not to step {step.index} of execution {execution.id}")
    if candidate is None:
        raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                     f"{body.segment} is not a candidate of step {step.index} (its cloud was too small to rank)")
    if candidate.sim_status != CandidateStatus.DONE or candidate.outcome_state is None:
        state = "failed to simulate" if candidate.sim_status == CandidateStatus.ERROR else "not been simulated yet"
        raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                     f"candidate {body.segment} of step {step.index} has {state}: simulate it first")
    if candidate.failure_cause is not None:
        raise _error(status.HTTP_422_UNPROCESSABLE_CONTENT,
                     f"the simulated outcome of {body.segment} is a failure ({candidate.failure_cause}): choose "
                     "another candidate, or mark the state as a failure instead")
    n_committed = sum(1 for s in _steps(session, execution.id) if s.action is not None) + 1
    reached = candidate.knot_type == info.goal
    final = reached or n_committed >= execution.step_limit
    # Everything slow (ranking the next state) happens before the execution row is claimed.
    prepared = (ctx.preparer.take(step_key(execution.id), source=state_digest(candidate.outcome_state))
                if ctx.preparer is not None and not final else None)
    if prepared is not None:
        assert prepared.state is not None
        next_state, next_cloud, next_candidates = prepared.state, prepared.cloud, prepared.candidates
        _fill_in_prepared(next_candidates, prepared)
        log.info("execution %s: step %d was prepared (%d of %d candidates simulated)", execution.id,
                 step.index + 1, len(prepared.finished()), prepared.count)
    else:
        next_state, next_cloud, next_candidates = _prepare_step(candidate.outcome_state, info,
                                                                None if final else lib)
    _bump(session, execution)
    next_step = Step(execution_id=execution.id, index=step.index + 1, state=next_state, cloud_xyz=next_cloud,
                     candidates=next_candidates)
    now = utcnow()
    step.action = body.segment
    step.result_is_knot = reached
    step.labeler_id = labeler.id
    step.committed_at = now
    session.add(next_step)
    if reached:
        execution.status = ExecutionStatus.COMPLETE
        execution.knot_type = candidate.knot_type
        execution.finished_at = now
    elif final:
        execution.status = ExecutionStatus.FAILED
        execution.failure_cause = f"action limit reached ({execution.step_limit}) without the {info.goal} knot"
        execution.finished_at = now
    _commit_or_conflict(session, execution)
    ctx.simulator.drop_step(step.id)
    if prepared is not None:
        _adopt_running(ctx, next_step, lib, info, prepared)
    if not final:
        _auto_simulate(session, ctx, execution, next_step, lib, info)
    ctx.changed(execution.id)
    if reached:
        try:
            on_execution_completed(ctx.session_factory, task=execution.task,
                                   every_n=ctx.settings.retrain_every_n_executions)
        except Exception:  # noqa: BLE001 - the label is saved; retraining is best effort
            log.exception("the retraining hook failed after execution %s completed", execution.id)


def _commit_or_conflict(session: Session, execution: Execution) -> None:
    try:
        session.commit()
    except (StaleDataError, IntegrityError):
        session.rollback()
        raise _error(status.HTTP_409_CONFLICT,
                     f"execution {execution.id} was changed by another request at the same time; reload") from None


def mark_failure(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> None:
    execution = _load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    _require_open(execution, "mark a failure")
    step = _current_step(session, execution, body.step, action="mark as failure")
    _bump(session, execution)
    session.add(FailureState(task=execution.task, execution_id=execution.id, step_id=step.id, state=step.state,
                             cloud_xyz=step.cloud_xyz, labeler_id=labeler.id))
    execution.status = ExecutionStatus.FAILED
    execution.failure_cause = f"step {step.index} marked as a failure state by {labeler.name}"
    execution.finished_at = utcnow()
    _commit_or_conflict(session, execution)
    ctx.simulator.drop_step(step.id)
    ctx.changed(execution.id)


def skip(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> None:
    execution = _load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    _require_open(execution, "skip")
    _bump(session, execution)
    execution.status = ExecutionStatus.ABANDONED
    execution.failure_cause = f"skipped by {labeler.name}"
    execution.finished_at = utcnow()
    _commit_or_conflict(session, execution)
    for step in _steps(session, execution.id):
        ctx.simulator.drop_step(step.id)
    ctx.changed(execution.id)


def undo(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> str:
    """Reverse the last labeling action; returns what was undone (commit, failure, skip)."""
    execution = _load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    steps = _steps(session, execution.id)
    current = steps[-1]
    failure = session.scalar(select(FailureState).where(FailureState.execution_id == execution.id,
                                                        FailureState.step_id == current.id))
    undone: str
    if execution.status == ExecutionStatus.ABANDONED:
        undone = "skip"
    elif execution.status == ExecutionStatus.FAILED and failure is not None:
        undone = "failure"
    elif len(steps) >= 2:
        undone = "commit"
    else:
        raise _error(status.HTTP_409_CONFLICT, f"nothing to undo in execution {execution.id}: no step was committed")
    _bump(session, execution)
    if undone == "failure":
        session.delete(failure)
    elif undone == "commit":
        previous = steps[-2]
        session.delete(current)
        previous.action = None
        previous.result_is_knot = None
        previous.labeler_id = None
        previous.committed_at = None
        ctx.simulator.drop_step(current.id)
    execution.status = ExecutionStatus.IN_PROGRESS
    execution.knot_type = None
    execution.failure_cause = None
    execution.finished_at = None
    _commit_or_conflict(session, execution)
    ctx.changed(execution.id)
    log.info("%s undid the last %s of execution %s", labeler.name, undone, execution.id)
    return undone


def resample(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> None:
    execution = _load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    _require_open(execution, "resample")
    steps = _steps(session, execution.id)
    if len(steps) != 1 or steps[0].action is not None:
        raise _error(status.HTTP_409_CONFLICT,
                     f"cannot resample execution {execution.id}: a step was committed already (undo first)")
    lib = _library_for(ctx, execution)
    info = _task_info_or_default(execution)
    seed = body.seed if body.seed is not None else ((execution.seed or 0) + 1) % 2**31
    mode = "perturbed" if perturbation_available() else "library_start"
    state = _initial_state(ctx, lib, info, seed=seed, mode=mode, start_segment=None)
    step = steps[0]
    new_state, new_cloud, new_candidates = _prepare_step(state, info, lib)
    _bump(session, execution)
    for candidate in list(step.candidates):
        session.delete(candidate)
    session.flush()  # the old candidates' (step, segment) pairs must be gone before the new ones
    step.state = new_state
    step.cloud_xyz = new_cloud
    step.candidates = new_candidates
    execution.seed = seed
    execution.initial_state = state
    _commit_or_conflict(session, execution)
    ctx.simulator.drop_step(step.id)
    _auto_simulate(session, ctx, execution, step, lib, info)
    ctx.changed(execution.id)


def replay(session: Session, execution_id: int, step_index: int, segment: str) -> dict[str, Any]:
    _load_execution(session, execution_id)
    step_id = session.scalar(select(Step.id).where(Step.execution_id == execution_id, Step.index == step_index))
    if step_id is None:
        raise _error(status.HTTP_404_NOT_FOUND, f"execution {execution_id} has no step {step_index}")
    candidate = session.scalar(select(Candidate).where(Candidate.step_id == step_id,
                                                       Candidate.segment_name == segment))
    if candidate is None:
        raise _error(status.HTTP_404_NOT_FOUND, f"step {step_index} of execution {execution_id} has no candidate "
                                                f"{segment!r}")
    if candidate.replay_rope is None or candidate.replay_grippers is None:
        why = ("was not executed (" + (candidate.failure_cause or "no motion") + ")"
               if candidate.sim_status == CandidateStatus.DONE else f"is {public_status(candidate)}")
        raise _error(status.HTTP_409_CONFLICT, f"candidate {segment} of step {step_index} has no replay: it {why}")
    rope = np.asarray(candidate.replay_rope, np.float64)
    n = rope.shape[0]
    times = candidate.replay_time if candidate.replay_time is not None else np.arange(n) / 15.0
    opening = candidate.replay_opening if candidate.replay_opening is not None else np.zeros((n, 2))
    return {
        "execution_id": execution_id, "step": step_index, "segment": segment, "n_frames": n,
        "time": np.asarray(times, np.float64).round(4).tolist(),
        "rope": rope.round(5).tolist(),
        "gripper_hmats": np.asarray(candidate.replay_grippers, np.float64).round(5).tolist(),
        "opening": np.asarray(opening, np.float64).round(5).tolist(),
    }


def recover(ctx: LabelingContext) -> int:
    """After a (re)start: queue again what was requested and not finished, on the current steps of
    in-progress executions. Returns the number of candidates queued."""
    n = 0
    with ctx.session_factory() as session:
        executions = list(session.scalars(
            select(Execution).where(Execution.status == ExecutionStatus.IN_PROGRESS)
            .options(defer(Execution.initial_state))))
        for execution in executions:
            lib = ctx.libraries.by_row_id(execution.library_id)
            if lib is None:
                continue
            last = session.scalar(select(func.max(Step.index)).where(Step.execution_id == execution.id))
            step = session.scalar(select(Step).where(Step.execution_id == execution.id, Step.index == last))
            if step is None:
                continue
            try:
                info = task_info(execution.task)
            except KeyError:
                continue
            waiting = list(session.scalars(
                select(Candidate).where(Candidate.step_id == step.id, Candidate.requested_at.is_not(None),
                                        Candidate.sim_status == CandidateStatus.PENDING)
                .options(*[defer(c) for c in _UNSIMULATED_ARRAYS])))
            seq = ctx.simulator.next_request_seq()
            n += len(ctx.simulator.submit(
                ctx.simulator.make_request(candidate=c, step=step, segment=lib.library[c.segment_name],
                                           mdp=info.mdp, request_seq=seq)
                for c in waiting if c.segment_name in lib.library.names))
    return n
