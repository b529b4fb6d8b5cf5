"""Executions: listing and detail, and the labeling session (start, current step, simulate, events,
replay, commit, failure, undo, skip, resample). The routes are thin: ``server.labeling.actions``
(one transaction each) and ``server.labeling.views`` hold the logic; their errors
(``server.labeling.errors``) are answered as 404 / 409 / 422 by ``server.errors``. Every mutation
names its labeler (409 on a concurrent or stale change, the database unchanged on any error).
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.responses import StreamingResponse
from sqlalchemy import func, select
from sqlalchemy.orm import Session, defer, joinedload
from starlette.concurrency import run_in_threadpool

from db.models import Candidate, Execution, ExecutionSource, ExecutionStatus, Labeler, Step
from server.deps import LabelerDep, SessionDep
from server.errors import error_responses
from server.labeling import actions, views
from server.labeling.context import LabelingContext
from server.labeling.views import execution_summary
from server.schemas.common import IdPath, LimitQuery, OffsetQuery, Page, StepPath
from server.schemas.executions import ExecutionPublic, ExecutionSummary, StepSummary
from server.schemas.labeling import (
    CommitRequest,
    CurrentStep,
    ExecutionCreate,
    ExecutionStarted,
    PreparedPublic,
    Replay,
    ResampleRequest,
    SimulateRequest,
    SimulateResponse,
    StepRequest,
    VersionedBody,
)


def get_labeling(request: Request) -> LabelingContext:
    try:
        return request.app.state.labeling
    except AttributeError:
        raise RuntimeError("the app has not been started (its lifespan did not run)") from None


LabelingDep = Annotated[LabelingContext, Depends(get_labeling)]

router = APIRouter(prefix="/executions", tags=["executions"])


def _step_counts(session: Session, execution_ids: list[int]) -> dict[int, tuple[int, int]]:
    rows = session.execute(
        select(Step.execution_id, func.count(), func.count(Step.action))
        .where(Step.execution_id.in_(execution_ids))
        .group_by(Step.execution_id)
    ).all()
    return {execution_id: (n, n_committed) for execution_id, n, n_committed in rows}


_summary = execution_summary


@router.get(
    "", summary="List executions, newest first", response_model=Page[ExecutionSummary], responses=error_responses(422)
)
def list_executions(
    session: SessionDep,
    task: Annotated[str | None, Query(description="Only this task.")] = None,
    status_filter: Annotated[ExecutionStatus | None, Query(alias="status", description="Only this status.")] = None,
    source: Annotated[ExecutionSource | None, Query(description="Only human or only oracle executions.")] = None,
    labeler: Annotated[str | None, Query(alias="by", description="Only executions started by this labeler.")] = None,
    limit: LimitQuery = 50,
    offset: OffsetQuery = 0,
) -> Page[ExecutionSummary]:
    # The labeler filter is `by`, not `labeler`: `?labeler=` names the requesting labeler elsewhere.
    query = select(Execution)
    if task is not None:
        query = query.where(Execution.task == task)
    if status_filter is not None:
        query = query.where(Execution.status == status_filter)
    if source is not None:
        query = query.where(Execution.source == source)
    if labeler is not None:
        query = query.join(Execution.labeler).where(Labeler.name == labeler)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    # Arrays are not needed for a listing: keep the initial-state blobs out of the query.
    executions = list(
        session.scalars(
            query.options(joinedload(Execution.labeler), joinedload(Execution.library), defer(Execution.initial_state))
            .order_by(Execution.id.desc())
            .limit(limit)
            .offset(offset)
        )
    )
    counts = _step_counts(session, [e.id for e in executions])
    items = [ExecutionSummary(**_summary(e, *counts.get(e.id, (0, 0)))) for e in executions]
    return Page(items=items, total=total, limit=limit, offset=offset)


@router.get(
    "/prepared",
    summary="Steps prepared ahead: the next random start of a task, the likely next step of an execution",
    description="In worker time the candidate simulations leave idle (server setting `prepare_ahead`), the "
    "server prepares the next random start of each task and `initial_state_from` after a random start, and "
    "the step after the most likely commit of an execution once its candidates are simulated: the state and "
    "its top `auto_simulate` candidates. A random start or that commit takes it.",
    response_model=list[PreparedPublic],
)
def list_prepared(labeling: LabelingDep) -> list[PreparedPublic]:
    return [PreparedPublic(**s) for s in (labeling.preparer.summaries() if labeling.preparer is not None else [])]


@router.post(
    "",
    summary="Start an execution",
    description="Creates an execution of `task` from an initial state (see `initial_state_from`), its step 0 "
    "with the observed cloud and every library segment ranked by cheap registration cost; the top candidates "
    "start simulating at once (server setting `auto_simulate`). A start without `seed` and `start_segment` "
    "takes the prepared start if its state is ready (see `GET /executions/prepared`). `order` agreement offers a "
    "start state another labeller labelled (409 if there is none), active the least sure of a pool of starts "
    "for a model (409 without a model); `start_offer` says how the start was chosen.",
    status_code=status.HTTP_201_CREATED,
    response_model=ExecutionStarted,
    responses=error_responses(400, 403, 404, 409, 422),
)
def create_execution(
    body: ExecutionCreate, session: SessionDep, labeler: LabelerDep, labeling: LabelingDep
) -> ExecutionStarted:
    execution_id, offer = actions.start_execution(session, labeling, body, labeler)
    return ExecutionStarted(**get_execution(execution_id, session).model_dump(), start_offer=offer)


@router.get(
    "/{execution_id}",
    summary="One execution with its steps",
    response_model=ExecutionPublic,
    responses=error_responses(404, 422),
)
def get_execution(execution_id: IdPath, session: SessionDep) -> ExecutionPublic:
    execution = session.get(
        Execution,
        execution_id,
        options=[joinedload(Execution.labeler), joinedload(Execution.library), defer(Execution.initial_state)],
    )
    if execution is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"execution {execution_id} not found")
    steps = session.execute(
        select(Step.id, Step.index, Step.action, Step.result_is_knot, Step.unsure, Labeler.name, Step.created_at,
               Step.committed_at)
        .outerjoin(Labeler, Step.labeler_id == Labeler.id)
        .where(Step.execution_id == execution_id)
        .order_by(Step.index)
    ).all()
    n_candidates = dict(
        session.execute(
            select(Candidate.step_id, func.count())
            .where(Candidate.step_id.in_([row[0] for row in steps]))
            .group_by(Candidate.step_id)
        ).all()
    )
    step_items = [
        StepSummary(
            index=index,
            action=action,
            result_is_knot=knot,
            unsure=unsure,
            labeler=name,
            created_at=created,
            committed_at=committed,
            n_candidates=n_candidates.get(step_id, 0),
        )
        for step_id, index, action, knot, unsure, name, created, committed in steps
    ]
    n_committed = sum(1 for item in step_items if item.action is not None)
    return ExecutionPublic(**_summary(execution, len(step_items), n_committed), steps=step_items)


def _view(session: Session, labeling: LabelingContext, execution_id: int) -> CurrentStep:
    session.expire_all()  # a fresh read after the action's commit
    return CurrentStep(**views.current_view(session, labeling, execution_id))


@router.get(
    "/{execution_id}/current",
    summary="The current step: state, ranked candidates with their simulation status and outcome",
    response_model=CurrentStep,
    responses=error_responses(404, 409),
)
def get_current(execution_id: IdPath, session: SessionDep, labeling: LabelingDep) -> CurrentStep:
    return _view(session, labeling, execution_id)


@router.post(
    "/{execution_id}/steps/{step}/simulate",
    summary="Simulate the top candidates of the current step (or named ones)",
    description="Queues the `count` best-ranked candidates (or `segments`) that are not simulated yet; results "
    "arrive in GET current and in the events stream as each finishes. Simulations are deterministic, so asking "
    "again never simulates a candidate twice.",
    response_model=SimulateResponse,
    responses=error_responses(400, 403, 404, 409, 422),
)
def simulate_candidates(
    execution_id: IdPath, step: StepPath, session: SessionDep, labeler: LabelerDep, labeling: LabelingDep,
    body: SimulateRequest | None = None,
) -> SimulateResponse:
    return SimulateResponse(**actions.simulate(session, labeling, execution_id, step, body or SimulateRequest()))


@router.get(
    "/{execution_id}/steps/{step}/candidates/{segment}/replay",
    summary="A simulated candidate's replay frames (rope nodes, gripper poses and openings)",
    response_model=Replay,
    responses=error_responses(404, 409),
)
def get_replay(execution_id: IdPath, step: StepPath, segment: str, session: SessionDep) -> Replay:
    return Replay(**views.replay(session, execution_id, step, segment))


@router.post(
    "/{execution_id}/commit",
    summary="Commit a simulated candidate of the current step; returns the next current step",
    response_model=CurrentStep,
    responses=error_responses(400, 403, 404, 409, 422),
)
def commit_candidate(
    execution_id: IdPath, body: CommitRequest, session: SessionDep, labeler: LabelerDep, labeling: LabelingDep
) -> CurrentStep:
    actions.commit(session, labeling, execution_id, body, labeler)
    return _view(session, labeling, execution_id)


@router.post(
    "/{execution_id}/failure",
    summary="Mark the current state as a failure state (the knot cannot be tied from it); ends the execution",
    response_model=CurrentStep,
    responses=error_responses(400, 403, 404, 409, 422),
)
def mark_failure(
    execution_id: IdPath, body: StepRequest, session: SessionDep, labeler: LabelerDep, labeling: LabelingDep
) -> CurrentStep:
    actions.mark_failure(session, labeling, execution_id, body, labeler)
    return _view(session, labeling, execution_id)


@router.post(
    "/{execution_id}/undo",
    summary="Undo the last commit, failure mark or skip (reopens a finished execution)",
    response_model=CurrentStep,
    responses=error_responses(400, 403, 404, 409, 422),
)
def undo(
    execution_id: IdPath, session: SessionDep, labeler: LabelerDep, labeling: LabelingDep,
    body: VersionedBody | None = None,
) -> CurrentStep:
    actions.undo(session, labeling, execution_id, body or VersionedBody(), labeler)
    return _view(session, labeling, execution_id)


@router.post(
    "/{execution_id}/skip",
    summary="Abandon this execution (status abandoned)",
    response_model=CurrentStep,
    responses=error_responses(400, 403, 404, 409, 422),
)
def skip(
    execution_id: IdPath, session: SessionDep, labeler: LabelerDep, labeling: LabelingDep,
    body: VersionedBody | None = None,
) -> CurrentStep:
    actions.skip(session, labeling, execution_id, body or VersionedBody(), labeler)
    return _view(session, labeling, execution_id)


@router.post(
    "/{execution_id}/resample",
    summary="Replace the initial state with a new one (only at step 0, before any commit)",
    response_model=CurrentStep,
    responses=error_responses(400, 403, 404, 409, 422),
)
def resample(
    execution_id: IdPath, session: SessionDep, labeler: LabelerDep, labeling: LabelingDep,
    body: ResampleRequest | None = None,
) -> CurrentStep:
    actions.resample(session, labeling, execution_id, body or ResampleRequest(), labeler)
    return _view(session, labeling, execution_id)


def _snapshot(labeling: LabelingContext, execution_id: int) -> dict[str, Any]:
    with labeling.session_factory() as session:
        view = views.current_view(session, labeling, execution_id)
    view.pop("state")  # arrays: the page has them from GET current
    return json.loads(json.dumps(view, default=str))


def _sse(event: str, data: dict[str, Any]) -> str:
    return f"event: {event}\ndata: {json.dumps(data, default=str)}\n\n"


@router.get(
    "/{execution_id}/events",
    summary="Server-Sent Events: the current step, then each candidate as its simulation status changes",
    description="Events: `snapshot` (the current step without arrays, first), `candidate` (one candidate, as in "
    "GET current), `execution` (the execution changed: commit, undo, ...; reload GET current). With "
    "`stop_when_idle=true` the stream ends once nothing is queued or running.",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}, **error_responses(404)},
)
async def stream_events(
    execution_id: IdPath,
    request: Request,
    labeling: LabelingDep,
    stop_when_idle: Annotated[bool, Query(description="End the stream when no simulation is queued or running.")]
    = False,
) -> StreamingResponse:
    # Subscribe before the snapshot, so that nothing happening in between is missed.
    queue, unsubscribe = labeling.broker.subscribe(execution_id)
    try:
        snapshot = await run_in_threadpool(_snapshot, labeling, execution_id)  # 404 before the stream starts
    except BaseException:
        unsubscribe()
        raise

    def idle(view: dict[str, Any]) -> bool:
        return view["progress"]["queued"] + view["progress"]["running"] == 0

    async def body() -> AsyncIterator[str]:
        view = snapshot
        try:
            yield _sse("snapshot", view)
            if stop_when_idle and idle(view):
                return
            while True:
                try:
                    event, data = await asyncio.wait_for(queue.get(), timeout=10.0)
                except TimeoutError:
                    if await request.is_disconnected():
                        return
                    yield ": keep-alive\n\n"
                    continue
                if event == "closed":
                    return
                yield _sse(event, data)
                if stop_when_idle:
                    view = await run_in_threadpool(_snapshot, labeling, execution_id)
                    if idle(view):
                        return
        finally:
            unsubscribe()

    return StreamingResponse(body(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
