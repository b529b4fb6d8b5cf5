from __future__ import annotations

import datetime as dt

from pydantic import BaseModel, Field

from db.models import ExecutionSource, ExecutionStatus


class StepSummary(BaseModel):
    index: int
    action: str | None = Field(description="Committed segment name; null while the step is open.")
    result_is_knot: bool | None
    unsure: bool = Field(description="Committed as unsure: kept out of training's margin constraints.")
    labeler: str | None
    created_at: dt.datetime
    committed_at: dt.datetime | None
    n_candidates: int


class ExecutionSummary(BaseModel):
    id: int
    task: str
    seed: int | None
    status: ExecutionStatus
    source: ExecutionSource
    step_limit: int
    labeler: str | None
    library: str | None
    n_steps: int
    n_committed: int
    knot_type: str | None
    failure_cause: str | None
    version: int = Field(description="Optimistic-concurrency counter; changes with every update.")
    created_at: dt.datetime
    updated_at: dt.datetime
    finished_at: dt.datetime | None


class ExecutionPublic(ExecutionSummary):
    steps: list[StepSummary]
