"""The labeling actions. Each function is one transaction: it checks everything first, then writes;
any error (a ``server.labeling.errors.LabelingError`` with a clear message) leaves the database
unchanged.

Lifecycle of an execution (status in brackets):

    start [in_progress] -> step 0 (state, cloud, every library segment ranked by cheap registration)
    simulate: queue the top candidates; workers fill in outcomes
    commit(step, segment): the candidate must be of the current step and simulated without error
        and without a failure cause (a failing outcome is not an action an expert would take: mark
        the state as a failure instead) -> next step from the candidate's outcome state;
        outcome ties the task's goal knot (its loose knot survives the pull test; rows simulated
        before the pull test: the loose knot) -> [complete]; action limit used up -> [failed]
    failure(step): the expert judges the knot cannot be tied from here -> failure_states row, [failed]
    skip -> [abandoned];  resample: new initial state (only at step 0, nothing committed)
    undo: reverses the last of: commit, failure mark, skip (reopens the execution)

Concurrency: every write bumps ``Execution.version`` first (SQLAlchemy's version counter), so of two
requests made against the same version only one succeeds; the other gets ``Conflict`` (409).
``expected_version`` lets a page say which version it saw.
"""

from __future__ import annotations

import logging
import secrets
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, defer
from sqlalchemy.orm.exc import StaleDataError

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
    StepReview,
)
from server.jobs.retrain import on_execution_completed
from server.labeling.context import LabelingContext
from server.labeling.errors import Conflict, InvalidInput, NotFound
from server.labeling.libraries import LoadedLibrary
from server.labeling.new_steps import (
    adopt_running,
    fill_in_prepared,
    initial_state,
    prepare_likely_next_step,
    prepare_step,
)
from server.labeling.prepared import start_key, step_key
from server.labeling.simulator import state_digest
from server.labeling.start_orders import ChosenStart, agreement_start, least_sure_start
from server.labeling.task_info import TaskInfo, perturbation_available, task_info
from server.labeling.views import (
    UNSIMULATED_ARRAYS,
    candidates_of,
    load_execution,
    progress,
    steps_of,
    task_info_of,
    ties,
)

log = logging.getLogger(__name__)


def start_execution(session: Session, ctx: LabelingContext, body: Any,
                    labeler: Labeler) -> tuple[int, dict[str, Any] | None]:
    """A new execution; returns its id and, for order agreement or active, how its start was chosen."""
    try:
        info = task_info(body.task)
    except KeyError as error:
        raise InvalidInput(str(error.args[0])) from None
    try:
        lib = ctx.libraries.get(body.task)
    except LookupError as error:
        raise InvalidInput(str(error)) from None
    if body.library is not None and body.library != lib.name:
        raise InvalidInput(f"library {body.library!r} is not loaded for task {body.task!r}; this server has "
                           f"{lib.name!r}")
    _check_order(body)
    mode = body.initial_state_from or ("perturbed" if perturbation_available() else "library_start")
    random_start = body.order == "random" and body.seed is None and body.start_segment is None
    key = start_key(body.task, mode, lib.row_id)
    prepared = ctx.preparer.take(key) if random_start and ctx.preparer is not None else None
    offer: dict[str, Any] | None = None
    seed: int | None
    if prepared is not None:
        assert prepared.seed is not None and prepared.state is not None
        seed, state, cloud, candidates = prepared.seed, prepared.state, prepared.cloud, prepared.candidates
    else:
        if body.order == "random":
            seed = body.seed if body.seed is not None else secrets.randbelow(2**31)
            state = initial_state(ctx, lib, info, seed=seed, mode=mode, start_segment=body.start_segment)
        else:
            chosen = _ordered_start(session, ctx, body, labeler, lib, info, mode)
            seed, state, offer = chosen.seed, chosen.state, chosen.offer
        state, cloud, candidates = prepare_step(state, info, lib)
    execution = Execution(task=body.task, seed=seed, library_id=lib.row_id, initial_state=state,
                          status=ExecutionStatus.IN_PROGRESS, source=ExecutionSource.HUMAN,
                          step_limit=info.max_actions, labeler_id=labeler.id)
    step = Step(index=0, state=state, cloud_xyz=cloud, candidates=candidates)
    execution.steps = [step]
    if prepared is not None:
        fill_in_prepared(candidates, prepared)
    session.add(execution)
    session.commit()
    if prepared is not None:
        adopt_running(ctx, step, lib, info, prepared)
    _auto_simulate(session, ctx, execution, step, lib, info)
    if random_start and ctx.preparer is not None:
        next_seed = secrets.randbelow(2**31)
        ctx.preparer.prepare(key, lib, info, lambda: prepare_step(initial_state(
            ctx, lib, info, seed=next_seed, mode=mode, start_segment=None, in_background=True), info, lib),
            seed=next_seed)
    prepare_likely_next_step(ctx, execution.id)  # its candidates may all be simulated already
    return execution.id, offer


DEFAULT_POOL = 8  # starts scored by order=active: ~8 perturbations and cheap registrations of the library


def _check_order(body: Any) -> None:
    """The start parameters that make sense with ``body.order`` (else 422, nothing written)."""
    if body.order != "active" and (body.model_id is not None or body.pool is not None):
        raise InvalidInput(f"model_id and pool choose among starts by a model's margins: only with order 'active', "
                           f"not {body.order!r}")
    if body.order == "agreement" and (body.seed is not None or body.start_segment is not None
                                      or body.initial_state_from is not None):
        raise InvalidInput("order 'agreement' takes a start state another labeller labelled: give no seed, "
                           "start_segment or initial_state_from")
    if body.order == "active" and body.start_segment is not None:
        raise InvalidInput("order 'active' chooses among random starts: give no start_segment")


def _ordered_start(session: Session, ctx: LabelingContext, body: Any, labeler: Labeler, lib: LoadedLibrary,
                   info: TaskInfo, mode: str) -> ChosenStart:
    if body.order == "agreement":
        return agreement_start(session, task=body.task, library_id=lib.row_id, labeler=labeler)
    n = body.pool if body.pool is not None else DEFAULT_POOL
    seeds = ([(body.seed + k) % 2**31 for k in range(n)] if body.seed is not None
             else [secrets.randbelow(2**31) for _ in range(n)])
    return least_sure_start(ctx, session, lib, info, mode=mode, model_id=body.model_id, seeds=seeds)


def simulate(session: Session, ctx: LabelingContext, execution_id: int, step_index: int, body: Any) -> dict[str, Any]:
    execution = load_execution(session, execution_id)
    _require_open(execution, "simulate")
    step = _current_step(session, execution, step_index, action="simulate candidates of")
    lib = _library_for(ctx, execution)
    if body.segments is None and body.count > len(lib.library):
        raise InvalidInput(f"count must be between 1 and {len(lib.library)} (the library's size), got "
                           f"{body.count}")
    info = task_info_of(execution)
    queued, already = request_simulations(session, ctx, execution, step, lib, info,
                                          count=body.count, segments=body.segments)
    candidates = candidates_of(session, step.id)
    return {"step": step.index, "queued": queued, "already": already, "progress": progress(candidates)}


def request_simulations(session: Session, ctx: LabelingContext, execution: Execution, step: Step,
                        lib: LoadedLibrary, info: TaskInfo, *, count: int,
                        segments: list[str] | None) -> tuple[list[str], list[str]]:
    candidates = list(session.scalars(
        select(Candidate).where(Candidate.step_id == step.id)
        .options(*[defer(c) for c in UNSIMULATED_ARRAYS]).order_by(Candidate.rank)))
    if segments is not None:
        by_name = {c.segment_name: c for c in candidates}
        unknown = [name for name in segments if name not in by_name]
        if unknown:
            raise NotFound(f"step {step.index} of execution {execution.id} has no candidates {unknown}")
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
    for candidate in to_queue:  # from the database: a simulation may have started or even finished by now
        ctx.candidate_changed(execution.id, candidate.id)
    return [c.segment_name for c in to_queue], already


def commit(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> None:
    execution = load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    if execution.status != ExecutionStatus.IN_PROGRESS:
        raise Conflict(f"cannot commit: execution {execution.id} is {execution.status.value} (already decided)")
    step = _current_step(session, execution, body.step, action="commit to")
    if step.action is not None:
        raise Conflict(f"step {step.index} was already committed ({step.action})")
    lib = _library_for(ctx, execution)
    info = task_info_of(execution)
    if body.segment not in lib.library.names:
        raise NotFound(f"library {lib.name} has no segment {body.segment!r}")
    candidate = session.scalar(select(Candidate).where(Candidate.step_id == step.id,
                                                       Candidate.segment_name == body.segment))
    if body.candidate_id is not None:
        named = session.get(Candidate, body.candidate_id, options=[defer(c) for c in UNSIMULATED_ARRAYS])
        if named is None:
            raise NotFound(f"candidate {body.candidate_id} not found")
        if candidate is None or named.id != candidate.id:
            where = session.execute(select(Step.execution_id, Step.index).where(Step.id == named.step_id)).one()
            raise InvalidInput(f"candidate {named.id} ({named.segment_name}) belongs to step {where[1]} of "
                               f"execution {where[0]}, not to step {step.index} of execution {execution.id}")
    if candidate is None:
        raise InvalidInput(f"{body.segment} is not a candidate of step {step.index} (its cloud was too small to "
                           "rank)")
    if candidate.sim_status != CandidateStatus.DONE or candidate.outcome_state is None:
        state = "failed to simulate" if candidate.sim_status == CandidateStatus.ERROR else "not been simulated yet"
        raise InvalidInput(f"candidate {body.segment} of step {step.index} has {state}: simulate it first")
    if candidate.failure_cause is not None:
        raise InvalidInput(f"the simulated outcome of {body.segment} is a failure ({candidate.failure_cause}): "
                           "choose another candidate, or mark the state as a failure instead")
    n_committed = sum(1 for s in steps_of(session, execution.id) if s.action is not None) + 1
    reached = ties(candidate, info.goal)  # the pull test's verdict (old rows: the loose knot)
    final = reached or n_committed >= execution.step_limit
    # Everything slow (ranking the next state) happens before the execution row is claimed.
    prepared = (ctx.preparer.take(step_key(execution.id), source=state_digest(candidate.outcome_state))
                if ctx.preparer is not None and not final else None)
    if prepared is not None:
        assert prepared.state is not None
        next_state, next_cloud, next_candidates = prepared.state, prepared.cloud, prepared.candidates
        fill_in_prepared(next_candidates, prepared)
        log.info("execution %s: step %d was prepared (%d of %d candidates simulated)", execution.id,
                 step.index + 1, len(prepared.finished()), prepared.count)
    else:
        next_state, next_cloud, next_candidates = prepare_step(candidate.outcome_state, info,
                                                                None if final else lib)
    _bump(session, execution)
    next_step = Step(execution_id=execution.id, index=step.index + 1, state=next_state, cloud_xyz=next_cloud,
                     candidates=next_candidates)
    now = utcnow()
    step.action = body.segment
    step.result_is_knot = reached
    step.unsure = body.unsure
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
        adopt_running(ctx, next_step, lib, info, prepared)
    if not final:
        _auto_simulate(session, ctx, execution, next_step, lib, info)
    ctx.changed(execution.id)
    if reached:
        try:
            on_execution_completed(ctx.session_factory, task=execution.task,
                                   every_n=ctx.settings.retrain_every_n_executions)
        except Exception:  # noqa: BLE001 - the label is saved; retraining is best effort
            log.exception("the retraining hook failed after execution %s completed", execution.id)


def mark_failure(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> None:
    execution = load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    _require_open(execution, "mark a failure")
    step = _current_step(session, execution, body.step, action="mark as failure")
    _bump(session, execution)
    session.add(FailureState(task=execution.task, execution_id=execution.id, step_id=step.id, state=step.state,
                             cloud_xyz=step.cloud_xyz, labeler_id=labeler.id))
    execution.status = ExecutionStatus.FAILED
    execution.failure_cause = f"step {step.index + 1} marked as a failure state by {labeler.name}"  # counted from 1
    execution.finished_at = utcnow()
    _commit_or_conflict(session, execution)
    ctx.simulator.drop_step(step.id)
    ctx.changed(execution.id)


def skip(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> None:
    execution = load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    _require_open(execution, "skip")
    _bump(session, execution)
    execution.status = ExecutionStatus.ABANDONED
    execution.failure_cause = f"skipped by {labeler.name}"
    execution.finished_at = utcnow()
    _commit_or_conflict(session, execution)
    for step in steps_of(session, execution.id):
        ctx.simulator.drop_step(step.id)
    ctx.changed(execution.id)


def undo(session: Session, ctx: LabelingContext, execution_id: int, body: Any, labeler: Labeler) -> str:
    """Reverse the last labeling action; returns what was undone (commit, failure, skip)."""
    execution = load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    steps = steps_of(session, execution.id)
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
        raise Conflict(f"nothing to undo in execution {execution.id}: no step was committed")
    _bump(session, execution)
    if undone == "failure":
        session.delete(failure)
    elif undone == "commit":
        previous = steps[-2]
        session.delete(current)
        previous.action = None
        previous.result_is_knot = None
        previous.unsure = False
        previous.labeler_id = None
        previous.committed_at = None
        # A review judged the undone action: the step's next commit may be another one.
        session.execute(delete(StepReview).where(StepReview.step_id == previous.id))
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
    execution = load_execution(session, execution_id)
    _check_version(execution, body.expected_version)
    _require_open(execution, "resample")
    steps = steps_of(session, execution.id)
    if len(steps) != 1 or steps[0].action is not None:
        raise Conflict(f"cannot resample execution {execution.id}: a step was committed already (undo first)")
    lib = _library_for(ctx, execution)
    info = task_info_of(execution)
    seed = body.seed if body.seed is not None else ((execution.seed or 0) + 1) % 2**31
    mode = "perturbed" if perturbation_available() else "library_start"
    state = initial_state(ctx, lib, info, seed=seed, mode=mode, start_segment=None)
    step = steps[0]
    new_state, new_cloud, new_candidates = prepare_step(state, info, lib)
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
                .options(*[defer(c) for c in UNSIMULATED_ARRAYS])))
            seq = ctx.simulator.next_request_seq()
            n += len(ctx.simulator.submit(
                ctx.simulator.make_request(candidate=c, step=step, segment=lib.library[c.segment_name],
                                           mdp=info.mdp, request_seq=seq)
                for c in waiting if c.segment_name in lib.library.names))
    return n


def _library_for(ctx: LabelingContext, execution: Execution) -> LoadedLibrary:
    lib = ctx.libraries.by_row_id(execution.library_id)
    if lib is None:
        name = execution.library.name if execution.library is not None else "?"
        raise Conflict(f"execution {execution.id} was labelled against library {name}, which this server has not "
                       "loaded")
    return lib


def _auto_simulate(session: Session, ctx: LabelingContext, execution: Execution, step: Step,
                   lib: LoadedLibrary, info: TaskInfo) -> None:
    if ctx.settings.auto_simulate > 0 and step.candidates:
        request_simulations(session, ctx, execution, step, lib, info,
                            count=ctx.settings.auto_simulate, segments=None)


def _current_step(session: Session, execution: Execution, step_index: int, *, action: str) -> Step:
    steps = steps_of(session, execution.id)
    by_index = {s.index: s for s in steps}
    if step_index not in by_index:
        raise NotFound(f"execution {execution.id} has no step {step_index}")
    current = steps[-1]
    if step_index != current.index:
        raise Conflict(f"cannot {action} step {step_index}: it is not the current step of execution "
                       f"{execution.id} (the current step is {current.index}); reload")
    return current


def _require_open(execution: Execution, action: str) -> None:
    if execution.status != ExecutionStatus.IN_PROGRESS:
        raise Conflict(f"cannot {action}: execution {execution.id} is {execution.status.value}")


def _check_version(execution: Execution, expected: int | None) -> None:
    if expected is not None and expected != execution.version:
        raise Conflict(f"execution {execution.id} is at version {execution.version}, not {expected}: it was "
                       "changed meanwhile (another tab?); reload")


def _bump(session: Session, execution: Execution) -> None:
    """Claim the execution: UPDATE ... WHERE version = seen (StaleDataError -> 409 if someone else won)."""
    execution.updated_at = utcnow()
    try:
        session.flush()
    except StaleDataError:
        session.rollback()
        raise _changed_meanwhile(execution) from None


def _commit_or_conflict(session: Session, execution: Execution) -> None:
    try:
        session.commit()
    except (StaleDataError, IntegrityError):
        session.rollback()
        raise _changed_meanwhile(execution) from None


def _changed_meanwhile(execution: Execution) -> Conflict:
    return Conflict(f"execution {execution.id} was changed by another request at the same time; reload")
