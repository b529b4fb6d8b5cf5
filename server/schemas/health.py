from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class HealthPublic(BaseModel):
    status: Literal["ok"]
    version: str
    database_revision: str | None = Field(description="Alembic revision of the database.")
    worker: Literal["running", "stopped", "disabled"]
    token_required: bool
