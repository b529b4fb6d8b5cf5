"""Shared schema pieces: paging, and the bounds of ids and step indexes.

SQLite's INTEGER is 64-bit signed: a larger id, offset or index cannot even be bound in a query (the
driver raises ``OverflowError``), so every id, step index and offset a request names is bounded here,
once, and is answered as 422 like any other invalid parameter."""

from __future__ import annotations

from typing import Annotated, Generic, TypeVar

from fastapi import Path, Query
from pydantic import BaseModel, ConfigDict, Field

T = TypeVar("T")

MAX_PAGE_SIZE = 500
DB_INT_MAX = 2**63 - 1  # SQLite's largest INTEGER

LimitQuery = Annotated[int, Query(ge=1, le=MAX_PAGE_SIZE, description="Page size.")]
OffsetQuery = Annotated[int, Query(ge=0, le=DB_INT_MAX, description="Number of items to skip.")]

RowId = Annotated[int, Field(ge=1, le=DB_INT_MAX)]
"""A database id in a body or an optional query parameter (``RowId | None``)."""
StepIndex = Annotated[int, Field(ge=0, le=DB_INT_MAX)]
"""A step's index in its execution (0: the initial state), in a body."""

IdPath = Annotated[int, Path(ge=1, le=DB_INT_MAX, description="The id.")]
StepPath = Annotated[int, Path(ge=0, le=DB_INT_MAX, description="Index of the step (0: the initial state).")]


class Page(BaseModel, Generic[T]):
    """One page of a list, newest first unless stated otherwise."""

    items: list[T]
    total: int
    limit: int
    offset: int


class ORMModel(BaseModel):
    model_config = ConfigDict(from_attributes=True)
