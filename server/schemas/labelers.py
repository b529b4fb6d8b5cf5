from __future__ import annotations

import datetime as dt

from pydantic import BaseModel, ConfigDict, Field

from server.deps import LABELER_NAME_PATTERN


class LabelerCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(
        pattern=LABELER_NAME_PATTERN,
        description="Short unique name (letters, digits, '_', '.', '-'; at most 64).",
        examples=["alice"],
    )
    display_name: str | None = Field(None, max_length=128, examples=["Alice Example"])


class LabelerPublic(BaseModel):
    id: int
    name: str
    display_name: str | None
    created_at: dt.datetime
    n_committed_steps: int = Field(description="Actions this labeler committed (all tasks).")
    n_executions: int = Field(description="Executions this labeler started.")
    labels_per_hour: float | None = Field(
        None, description="Commits per hour of labelling: the gaps between consecutive commits, breaks (over 15 "
        "minutes) left out (null: fewer than two commits in a session).")
    median_seconds_per_label: float | None = Field(
        None, description="The median gap between consecutive commits, breaks left out (null: as above).")
