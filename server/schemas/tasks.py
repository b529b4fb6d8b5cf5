from __future__ import annotations

from pydantic import BaseModel, Field


class TaskPublic(BaseModel):
    name: str
    goal: str = Field(description="The knot the task ties (core.knots.KnotType).")
    max_actions: int
    library: str | None = Field(description="The loaded demonstration library (name@sha256), or null.")
    library_error: str | None = Field(description="Why no library is loaded for this task (null when one is).")


class TaskList(BaseModel):
    items: list[TaskPublic]
    total: int
