from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from db.models import Job, JobStatus
from server.schemas.common import RowId


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: str = Field(min_length=1, max_length=64, description="A registered job kind (GET /api/jobs/kinds).")
    params: dict[str, Any] = Field(default_factory=dict, description="Validated against the kind's schema.")
    after_job_id: RowId | None = Field(None, description="Start only after this job succeeded.")


class JobPublic(BaseModel):
    id: int
    kind: str
    params: dict[str, Any]
    status: JobStatus
    progress: float = Field(ge=0.0, le=1.0)
    message: str | None
    result: dict[str, Any] | None
    error: str | None
    cancel_requested: bool
    created_by: str | None = Field(description="Labeler who submitted it; null for automatic jobs.")
    rerun_of_id: int | None
    after_job_id: int | None
    trigger: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    updated_at: dt.datetime

    @classmethod
    def from_row(cls, job: Job) -> JobPublic:
        return cls(
            id=job.id,
            kind=job.kind,
            params=job.params,
            status=job.status,
            progress=job.progress,
            message=job.message,
            result=job.result,
            error=job.error,
            cancel_requested=job.cancel_requested,
            created_by=job.created_by.name if job.created_by is not None else None,
            rerun_of_id=job.rerun_of_id,
            after_job_id=job.after_job_id,
            trigger=job.trigger,
            created_at=job.created_at,
            started_at=job.started_at,
            finished_at=job.finished_at,
            updated_at=job.updated_at,
        )


class JobKindPublic(BaseModel):
    name: str
    description: str
    params_schema: dict[str, Any] = Field(description="JSON Schema of the kind's params.")
