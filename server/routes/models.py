"""Trained MMQE models (written by the train job)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from sqlalchemy import func, select
from sqlalchemy.orm import joinedload

from db.models import TrainedModel
from server.deps import SessionDep
from server.errors import error_responses
from server.schemas.common import IdPath, LimitQuery, OffsetQuery, Page
from server.schemas.models import TrainedModelPublic, TrainedModelSummary

router = APIRouter(prefix="/models", tags=["models"])


@router.get(
    "",
    summary="List trained models, newest first",
    response_model=Page[TrainedModelSummary],
    responses=error_responses(422),
)
def list_models(
    session: SessionDep,
    task: Annotated[str | None, Query(description="Only models of this task.")] = None,
    limit: LimitQuery = 50,
    offset: OffsetQuery = 0,
) -> Page[TrainedModelSummary]:
    query = select(TrainedModel)
    if task is not None:
        query = query.where(TrainedModel.task == task)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    models = session.scalars(
        query.options(joinedload(TrainedModel.library)).order_by(TrainedModel.id.desc()).limit(limit).offset(offset)
    )
    return Page(items=[TrainedModelSummary.from_row(m) for m in models], total=total, limit=limit, offset=offset)


@router.get(
    "/{model_id}",
    summary="One trained model with its weights",
    response_model=TrainedModelPublic,
    responses=error_responses(404, 422),
)
def get_model(model_id: IdPath, session: SessionDep) -> TrainedModelPublic:
    model = session.get(TrainedModel, model_id, options=[joinedload(TrainedModel.library)])
    if model is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"model {model_id} not found")
    return TrainedModelPublic.from_row(model)
