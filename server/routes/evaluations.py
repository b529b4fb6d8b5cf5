"""Evaluation runs (written by the evaluate job) and their episodes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from sqlalchemy import func, select
from sqlalchemy.orm import selectinload

from db.models import EvaluationRun
from server.deps import SessionDep
from server.errors import error_responses
from server.schemas.common import IdPath, LimitQuery, OffsetQuery, Page, RowId
from server.schemas.evaluations import EvaluationRunPublic, EvaluationRunSummary

router = APIRouter(prefix="/evaluations", tags=["evaluations"])


@router.get(
    "",
    summary="List evaluation runs, newest first",
    response_model=Page[EvaluationRunSummary],
    responses=error_responses(422),
)
def list_evaluations(
    session: SessionDep,
    task: Annotated[str | None, Query(description="Only this task.")] = None,
    policy: Annotated[str | None, Query(description="Only this policy.")] = None,
    model_id: Annotated[RowId | None, Query(description="Only runs of this model.")] = None,
    limit: LimitQuery = 50,
    offset: OffsetQuery = 0,
) -> Page[EvaluationRunSummary]:
    query = select(EvaluationRun)
    if task is not None:
        query = query.where(EvaluationRun.task == task)
    if policy is not None:
        query = query.where(EvaluationRun.policy == policy)
    if model_id is not None:
        query = query.where(EvaluationRun.model_id == model_id)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    runs = session.scalars(query.order_by(EvaluationRun.id.desc()).limit(limit).offset(offset))
    return Page(
        items=[EvaluationRunSummary.model_validate(run) for run in runs], total=total, limit=limit, offset=offset
    )


@router.get(
    "/{run_id}",
    summary="One evaluation run with its episodes",
    response_model=EvaluationRunPublic,
    responses=error_responses(404, 422),
)
def get_evaluation(run_id: IdPath, session: SessionDep) -> EvaluationRunPublic:
    run = session.get(EvaluationRun, run_id, options=[selectinload(EvaluationRun.episodes)])
    if run is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"evaluation run {run_id} not found")
    return EvaluationRunPublic.model_validate(run)
