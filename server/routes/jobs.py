"""Background jobs: submit (parameters validated per kind), list, inspect, cancel, rerun."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.orm import Session, joinedload

from db.models import Job, JobStatus
from server.deps import LabelerDep, SessionDep, WorkerDep
from server.errors import error_responses, summarize_validation_errors
from server.jobs.registry import UnknownJobKind, registered_job_kinds
from server.jobs.service import JobStateError, enqueue_job, request_cancel, rerun_job
from server.schemas.common import IdPath, LimitQuery, OffsetQuery, Page
from server.schemas.jobs import JobCreate, JobKindPublic, JobPublic

router = APIRouter(prefix="/jobs", tags=["jobs"])


def _get_job(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id, options=[joinedload(Job.created_by)])
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"job {job_id} not found")
    return job


def _validation_exception(error: ValidationError, kind: str) -> HTTPException:
    errors = [{"loc": ["body", "params", *e["loc"]], "msg": e["msg"], "type": e["type"]} for e in error.errors()]
    summary = summarize_validation_errors(errors).removeprefix("invalid request: ")
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"invalid params for job kind {kind!r}: {summary}")


@router.get("/kinds", summary="Registered job kinds and their parameter schemas", response_model=list[JobKindPublic])
def list_job_kinds() -> list[JobKindPublic]:
    return [
        JobKindPublic(name=kind.name, description=kind.description, params_schema=kind.params_json_schema())
        for kind in registered_job_kinds()
    ]


@router.post(
    "",
    summary="Submit a job",
    status_code=status.HTTP_201_CREATED,
    response_model=JobPublic,
    responses=error_responses(400, 403, 404, 422),
)
def create_job(body: JobCreate, session: SessionDep, labeler: LabelerDep, worker: WorkerDep) -> JobPublic:
    try:
        job = enqueue_job(
            session, kind=body.kind, params=body.params, created_by=labeler, after_job_id=body.after_job_id
        )
    except UnknownJobKind as error:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(error)) from None
    except ValidationError as error:
        raise _validation_exception(error, body.kind) from None
    except LookupError as error:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"after_job_id: {error.args[0]}") from None
    session.commit()
    if worker is not None:
        worker.wake()
    return JobPublic.from_row(job)


@router.get("", summary="List jobs, newest first", response_model=Page[JobPublic], responses=error_responses(422))
def list_jobs(
    session: SessionDep,
    status_filter: Annotated[JobStatus | None, Query(alias="status", description="Only jobs in this status.")] = None,
    kind: Annotated[str | None, Query(description="Only jobs of this kind.")] = None,
    limit: LimitQuery = 50,
    offset: OffsetQuery = 0,
) -> Page[JobPublic]:
    query = select(Job)
    if status_filter is not None:
        query = query.where(Job.status == status_filter)
    if kind is not None:
        query = query.where(Job.kind == kind)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    jobs = session.scalars(
        query.options(joinedload(Job.created_by)).order_by(Job.id.desc()).limit(limit).offset(offset)
    )
    return Page(items=[JobPublic.from_row(job) for job in jobs], total=total, limit=limit, offset=offset)


@router.get("/{job_id}", summary="One job", response_model=JobPublic, responses=error_responses(404, 422))
def get_job(job_id: IdPath, session: SessionDep) -> JobPublic:
    return JobPublic.from_row(_get_job(session, job_id))


@router.post(
    "/{job_id}/cancel",
    summary="Cancel a job",
    description="A queued job is cancelled at once. A running job is asked to stop: it ends as "
    "`cancelled` at its next progress report, or is killed after the grace period.",
    response_model=JobPublic,
    responses=error_responses(400, 403, 404, 409),
)
def cancel_job(job_id: IdPath, session: SessionDep, labeler: LabelerDep, worker: WorkerDep) -> JobPublic:
    job = _get_job(session, job_id)
    try:
        request_cancel(session, job)
    except JobStateError as error:
        raise HTTPException(status.HTTP_409_CONFLICT, str(error)) from None
    session.commit()
    if worker is not None:
        worker.wake()
    return JobPublic.from_row(job)


@router.post(
    "/{job_id}/rerun",
    summary="Run a failed, interrupted or cancelled job again",
    description="Creates a new job with the same kind and parameters, linked by `rerun_of_id`.",
    status_code=status.HTTP_201_CREATED,
    response_model=JobPublic,
    responses=error_responses(400, 403, 404, 409, 422),
)
def rerun(job_id: IdPath, session: SessionDep, labeler: LabelerDep, worker: WorkerDep) -> JobPublic:
    job = _get_job(session, job_id)
    try:
        new_job = rerun_job(session, job, created_by=labeler)
    except JobStateError as error:
        raise HTTPException(status.HTTP_409_CONFLICT, str(error)) from None
    except UnknownJobKind as error:
        raise HTTPException(status.HTTP_409_CONFLICT, f"cannot rerun job {job_id}: {error}") from None
    except ValidationError as error:
        raise _validation_exception(error, job.kind) from None
    session.commit()
    if worker is not None:
        worker.wake()
    return JobPublic.from_row(new_job)
