"""Job state transitions in the database, shared by the API and the worker.

Every transition is a conditional UPDATE (``... WHERE status = <expected>``), so the API, the
worker thread and job processes can race without corrupting a job: exactly one wins, the
others see ``rowcount == 0``. Callers commit.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from db.base import utcnow
from db.models import RERUNNABLE_JOB_STATUSES, Job, JobStatus, Labeler
from db.session import execute_update
from server.jobs.registry import get_job_kind

INTERRUPTED_MESSAGE = "interrupted: the server stopped while the job was running; rerun it"


class JobStateError(Exception):
    """The requested transition is not possible from the job's current status."""


def enqueue_job(
    session: Session,
    *,
    kind: str,
    params: dict[str, Any],
    created_by: Labeler | None = None,
    after_job_id: int | None = None,
    rerun_of_id: int | None = None,
    trigger: str | None = None,
) -> Job:
    """Validate ``params`` for ``kind`` and add a queued job (flushed, not committed).

    Raises ``UnknownJobKind`` or pydantic ``ValidationError``; an unknown ``after_job_id`` is a
    ``LookupError``.
    """
    validated = get_job_kind(kind).validate_params(params)
    if after_job_id is not None and session.get(Job, after_job_id) is None:
        raise LookupError(f"job {after_job_id} not found")
    job = Job(
        kind=kind,
        params=validated,
        status=JobStatus.QUEUED,
        created_by=created_by,
        after_job_id=after_job_id,
        rerun_of_id=rerun_of_id,
        trigger=trigger,
    )
    session.add(job)
    session.flush()
    return job


def request_cancel(session: Session, job: Job) -> Job:
    """Cancel a queued job at once; ask a running one to stop (it ends as ``cancelled``)."""
    now = utcnow()
    cancelled = execute_update(
        session,
        update(Job)
        .where(Job.id == job.id, Job.status == JobStatus.QUEUED)
        .values(
            status=JobStatus.CANCELLED, cancel_requested=True, finished_at=now, message="cancelled before it started"
        ),
    )
    if not cancelled:
        flagged = execute_update(
            session, update(Job).where(Job.id == job.id, Job.status == JobStatus.RUNNING).values(cancel_requested=True)
        )
        if not flagged:
            session.refresh(job)
            raise JobStateError(
                f"job {job.id} is already {job.status.value}; only queued or running jobs can be cancelled"
            )
    session.refresh(job)
    return job


def rerun_job(session: Session, job: Job, *, created_by: Labeler | None = None) -> Job:
    """A new queued job with the same kind and parameters (validated again), linked to ``job``."""
    if job.status not in RERUNNABLE_JOB_STATUSES:
        allowed = ", ".join(sorted(s.value for s in RERUNNABLE_JOB_STATUSES))
        raise JobStateError(f"job {job.id} is {job.status.value}; only {allowed} jobs can be rerun")
    return enqueue_job(session, kind=job.kind, params=dict(job.params), created_by=created_by, rerun_of_id=job.id)


def mark_running_jobs_interrupted(session: Session) -> list[int]:
    """At server start: every job still marked running lost its process. Returns their ids."""
    ids = list(session.scalars(select(Job.id).where(Job.status == JobStatus.RUNNING)))
    if ids:
        session.execute(
            update(Job)
            .where(Job.id.in_(ids), Job.status == JobStatus.RUNNING)
            .values(status=JobStatus.INTERRUPTED, finished_at=utcnow(), message=INTERRUPTED_MESSAGE)
        )
    return ids


def claim_next_job(session: Session) -> Job | None:
    """Atomically move the oldest runnable queued job to running; None if there is none.

    A job waiting for ``after_job_id`` is runnable once that job succeeded, and is cancelled if
    that job ended otherwise.
    """
    queued = session.execute(
        select(Job.id, Job.after_job_id).where(Job.status == JobStatus.QUEUED).order_by(Job.id)
    ).all()
    prerequisites = {after for _, after in queued if after is not None}
    prerequisite_status = (
        dict(session.execute(select(Job.id, Job.status).where(Job.id.in_(prerequisites))).all())
        if prerequisites
        else {}
    )
    for job_id, after in queued:
        if after is not None:
            status = prerequisite_status.get(after)
            if status in (JobStatus.QUEUED, JobStatus.RUNNING):
                continue
            if status is not JobStatus.SUCCEEDED:
                # A deleted prerequisite (None) counts as not succeeded.
                ended = status.value if status is not None else "deleted"
                session.execute(
                    update(Job)
                    .where(Job.id == job_id, Job.status == JobStatus.QUEUED)
                    .values(
                        status=JobStatus.CANCELLED,
                        finished_at=utcnow(),
                        message=f"cancelled: prerequisite job {after} is {ended}",
                    )
                )
                continue
        claimed = execute_update(
            session,
            update(Job)
            .where(Job.id == job_id, Job.status == JobStatus.QUEUED)
            .values(status=JobStatus.RUNNING, started_at=utcnow(), progress=0.0, message="starting"),
        )
        if claimed:
            return session.get_one(Job, job_id, populate_existing=True)
    return None


def finish_job(
    session: Session,
    job_id: int,
    status: JobStatus,
    *,
    result: dict[str, Any] | None = None,
    error: str | None = None,
    message: str | None = None,
    progress: float | None = None,
) -> bool:
    """Record the end of a running job; False if it was not running any more (someone else
    already recorded its end, e.g. a restarted server marked it interrupted)."""
    values: dict[str, Any] = {"status": status, "finished_at": utcnow(), "result": result, "error": error}
    if message is not None:
        values["message"] = message
    if progress is not None:
        values["progress"] = progress
    return bool(
        execute_update(session, update(Job).where(Job.id == job_id, Job.status == JobStatus.RUNNING).values(**values))
    )
