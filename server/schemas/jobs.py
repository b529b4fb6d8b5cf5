from __future__ import annotations

import datetime as dt
import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from db.models import Job, JobStatus
from server.schemas.common import RowId


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: str = Field(min_length=1, max_length=64, description="A registered job kind (GET /api/jobs/kinds).")
    params: dict[str, Any] = Field(default_factory=dict, description="Validated against the kind's schema.")
    after_job_id: RowId | None = Field(None, description="Start only after this job succeeded.")

    @field_validator("params")
    @classmethod
    def _finite_params(cls, params: dict[str, Any]) -> dict[str, Any]:
        # JSON's NaN / Infinity would be stored as null (strict JSON has neither): refuse them.
        where = non_finite_path(params)
        if where is not None:
            raise ValueError(f"params{where} is not a finite number (NaN and infinities are not accepted)")
        return params


def non_finite_path(value: Any, path: str = "") -> str | None:
    """Where in ``value`` (nested dicts and lists) the first NaN or infinity is, e.g. ``.a[2]``; None if nowhere."""
    if isinstance(value, float) and not math.isfinite(value):
        return path
    if isinstance(value, dict):
        items: Any = ((f"{path}.{key}", item) for key, item in value.items())
    elif isinstance(value, (list, tuple)):
        items = ((f"{path}[{i}]", item) for i, item in enumerate(value))
    else:
        return None
    for where, item in items:
        found = non_finite_path(item, where)
        if found is not None:
            return found
    return None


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
