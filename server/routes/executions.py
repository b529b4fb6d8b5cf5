"""Executions: read-only listing and detail for now.

The labeling session API (start an execution, candidates ranked by registration cost, simulate,
commit, mark failure, undo, skip/resample, finish) grows here once the core pieces exist; its
writes go through ``Execution.version`` (optimistic concurrency: a stale write becomes 409) and,
when an execution completes, call ``server.jobs.retrain.on_execution_completed``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from sqlalchemy import func, select
from sqlalchemy.orm import Session, defer, joinedload

from db.models import Candidate, Execution, ExecutionSource, ExecutionStatus, Labeler, Step
from server.deps import SessionDep
from server.errors import error_responses
from server.schemas.common import LimitQuery, OffsetQuery, Page
from server.schemas.executions import ExecutionPublic, ExecutionSummary, StepSummary

router = APIRouter(prefix="/executions", tags=["executions"])


def _step_counts(session: Session, execution_ids: list[int]) -> dict[int, tuple[int, int]]:
    rows = session.execute(
        select(Step.execution_id, func.count(), func.count(Step.action))
        .where(Step.execution_id.in_(execution_ids))
        .group_by(Step.execution_id)
    ).all()
    return {execution_id: (n, n_committed) for execution_id, n, n_committed in rows}


def _summary(execution: Execution, n_steps: int, n_committed: int) -> dict:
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
    "/{execution_id}",
    summary="One execution with its steps",
    response_model=ExecutionPublic,
    responses=error_responses(404, 422),
)
def get_execution(execution_id: int, session: SessionDep) -> ExecutionPublic:
    execution = session.get(
        Execution,
        execution_id,
        options=[joinedload(Execution.labeler), joinedload(Execution.library), defer(Execution.initial_state)],
    )
    if execution is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"execution {execution_id} not found")
    steps = session.execute(
        select(Step.id, Step.index, Step.action, Step.result_is_knot, Labeler.name, Step.created_at, Step.committed_at)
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
            labeler=name,
            created_at=created,
            committed_at=committed,
            n_candidates=n_candidates.get(step_id, 0),
        )
        for step_id, index, action, knot, name, created, committed in steps
    ]
    n_committed = sum(1 for item in step_items if item.action is not None)
    return ExecutionPublic(**_summary(execution, len(step_items), n_committed), steps=step_items)
