"""Labelers: who is labelling. Registering a name is the only step needed to start labelling."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from db.models import Execution, Labeler, Step
from server.deps import LabelerDep, SessionDep
from server.errors import error_responses
from server.labeling.throughput import NO_THROUGHPUT, Throughput, throughput
from server.schemas.common import LimitQuery, OffsetQuery, Page
from server.schemas.labelers import LabelerCreate, LabelerPublic

router = APIRouter(prefix="/labelers", tags=["labelers"])


def _counts(session: Session, labeler_ids: list[int]) -> tuple[dict[int, int], dict[int, int]]:
    """Committed steps and started executions per labeler."""
    step_rows = session.execute(
        select(Step.labeler_id, func.count())
        .where(Step.labeler_id.in_(labeler_ids), Step.action.is_not(None))
        .group_by(Step.labeler_id)
    )
    execution_rows = session.execute(
        select(Execution.labeler_id, func.count())
        .where(Execution.labeler_id.in_(labeler_ids))
        .group_by(Execution.labeler_id)
    )
    steps = {labeler_id: n for labeler_id, n in step_rows if labeler_id is not None}
    executions = {labeler_id: n for labeler_id, n in execution_rows if labeler_id is not None}
    return steps, executions


def _public(labeler: Labeler, steps: dict[int, int], executions: dict[int, int],
            rates: dict[int, Throughput] | None = None) -> LabelerPublic:
    rate = (rates or {}).get(labeler.id, NO_THROUGHPUT)
    return LabelerPublic(
        id=labeler.id,
        name=labeler.name,
        display_name=labeler.display_name,
        created_at=labeler.created_at,
        n_committed_steps=steps.get(labeler.id, 0),
        n_executions=executions.get(labeler.id, 0),
        labels_per_hour=rate.labels_per_hour,
        median_seconds_per_label=rate.median_seconds_per_label,
    )


@router.post(
    "",
    summary="Register a labeler",
    status_code=status.HTTP_201_CREATED,
    response_model=LabelerPublic,
    responses=error_responses(400, 409, 422),
)
def create_labeler(body: LabelerCreate, session: SessionDep) -> LabelerPublic:
    labeler = Labeler(name=body.name, display_name=body.display_name)
    session.add(labeler)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise HTTPException(status.HTTP_409_CONFLICT, f"labeler {body.name!r} already exists") from None
    return _public(labeler, {}, {})


@router.get("", summary="List labelers with their label counts and throughput", response_model=Page[LabelerPublic])
def list_labelers(session: SessionDep, limit: LimitQuery = 100, offset: OffsetQuery = 0) -> Page[LabelerPublic]:
    total = session.scalar(select(func.count()).select_from(Labeler)) or 0
    labelers = list(session.scalars(select(Labeler).order_by(Labeler.name).limit(limit).offset(offset)))
    ids = [labeler.id for labeler in labelers]
    steps, executions = _counts(session, ids)
    rates = throughput(session, ids)
    return Page(
        items=[_public(labeler, steps, executions, rates) for labeler in labelers], total=total, limit=limit,
        offset=offset,
    )


@router.get(
    "/me",
    summary="The labeler this request names",
    description="Checks an identity: the labeler named by the `X-Knotlab-Labeler` header or `?labeler=`.",
    response_model=LabelerPublic,
    responses=error_responses(400, 403),
)
def who_am_i(labeler: LabelerDep, session: SessionDep) -> LabelerPublic:
    return _public(labeler, *_counts(session, [labeler.id]), throughput(session, [labeler.id]))


@router.get("/{name}", summary="One labeler", response_model=LabelerPublic, responses=error_responses(404))
def get_labeler(name: str, session: SessionDep) -> LabelerPublic:
    labeler = session.scalar(select(Labeler).where(Labeler.name == name))
    if labeler is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"labeler {name!r} not found")
    return _public(labeler, *_counts(session, [labeler.id]), throughput(session, [labeler.id]))
