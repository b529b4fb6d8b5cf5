from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ViewerInfo(BaseModel):
    enabled: bool
    port: int | None = Field(description="The local viser port (get_port(): viser moves on if the asked one is busy).")
    proxied: bool = Field(description="Whether the URL goes through the app (/viser/...) rather than viser's port.")
    url: str | None = Field(description="What the page embeds (an iframe src) to show `execution_id`.")
    execution_id: int | None
    view_key: str | None
    clients: list[dict[str, Any]]


class BindRequest(_Body):
    client_id: int
    execution_id: int


class PlayRequest(_Body):
    execution_id: int
    step: int = Field(ge=0)
    segment: str
    client_id: int | None = None
    view_key: str | None = None


class ControlRequest(_Body):
    action: Literal["pause", "resume", "seek"]
    frame: int | None = Field(None, ge=0)
    client_id: int | None = None
    view_key: str | None = None
    execution_id: int | None = None


class ViewerResult(BaseModel):
    n_clients: int
