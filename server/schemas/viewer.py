from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator

from server.schemas.common import RowId, StepIndex

VIEW_KEY_PATTERN = r"^[A-Za-z0-9_\-]{1,64}$"


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ViewerInfo(BaseModel):
    enabled: bool
    port: int | None = Field(description="The local viser port (get_port(): viser moves on if the asked one is "
                             "busy). It shows no execution to a client that connects to it directly.")
    url: str | None = Field(description="What the page embeds (an iframe src, a path on this app) to show "
                            "`execution_id`: the viser client through the app's checked proxy.")
    execution_id: int | None
    view_key: str | None
    clients: list[dict[str, Any]]


class BindRequest(_Body):
    """Which viewer shows ``execution_id``: one viser client, or every client of a page's view key
    (a page keeps its viser view across executions instead of reloading it)."""

    client_id: int | None = None
    view_key: str | None = Field(None, pattern=VIEW_KEY_PATTERN)
    execution_id: RowId

    @model_validator(mode="after")
    def _one_target(self) -> BindRequest:
        if (self.client_id is None) == (self.view_key is None):
            raise ValueError("give exactly one of client_id and view_key")
        return self


class PlayRequest(_Body):
    execution_id: RowId
    step: StepIndex
    segment: str
    client_id: int | None = None
    view_key: str | None = None


class ControlRequest(_Body):
    action: Literal["pause", "resume", "seek"]
    frame: int | None = Field(None, ge=0)
    client_id: int | None = None
    view_key: str | None = None
    execution_id: RowId | None = None


class ViewerResult(BaseModel):
    n_clients: int


class LayerVisibility(_Body):
    """Which of the expert's layers a view shows (a layer left out keeps its visibility)."""

    current_cloud: StrictBool | None = Field(None, description="The step's observed point cloud.")
    demo_cloud: StrictBool | None = Field(None, description="The chosen candidate's demonstration cloud.")
    warped_cloud: StrictBool | None = Field(None, description="That demo cloud warped (TPS-RPM) onto the current rope.")
    warped_paths: StrictBool | None = Field(None, description="The candidate's transferred gripper paths (l, r).")


class LayersRequest(_Body):
    """Show / hide layers in one viser client or in every client of a page's view key."""

    client_id: int | None = None
    view_key: str | None = Field(None, pattern=VIEW_KEY_PATTERN)
    layers: LayerVisibility = Field(default_factory=LayerVisibility)

    @model_validator(mode="after")
    def _one_target(self) -> LayersRequest:
        if (self.client_id is None) == (self.view_key is None):
            raise ValueError("give exactly one of client_id and view_key")
        return self


class LayersResult(BaseModel):
    n_clients: int
    n_drawn: int = Field(description="Clients that show a state (the page covers the view with a message until "
                         "one does).")
    visible: dict[str, bool] = Field(description="Every layer's visibility in this view now.")
