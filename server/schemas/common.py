"""Shared schema pieces: paging."""

from __future__ import annotations

from typing import Annotated, Generic, TypeVar

from fastapi import Query
from pydantic import BaseModel, ConfigDict

T = TypeVar("T")

MAX_PAGE_SIZE = 500

LimitQuery = Annotated[int, Query(ge=1, le=MAX_PAGE_SIZE, description="Page size.")]
OffsetQuery = Annotated[int, Query(ge=0, description="Number of items to skip.")]


class Page(BaseModel, Generic[T]):
    """One page of a list, newest first unless stated otherwise."""

    items: list[T]
    total: int
    limit: int
    offset: int


class ORMModel(BaseModel):
    model_config = ConfigDict(from_attributes=True)
