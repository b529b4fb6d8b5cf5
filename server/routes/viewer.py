"""The viser viewer: which URL a page embeds, binding clients to executions, replay playback, layers."""

from __future__ import annotations

import secrets
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, status

from db.models import Execution
from server.deps import SessionDep, SettingsDep
from server.errors import error_responses
from server.schemas.common import RowId
from server.schemas.viewer import (
    VIEW_KEY_PATTERN,
    BindRequest,
    ControlRequest,
    LayersRequest,
    LayersResult,
    PlayRequest,
    ViewerInfo,
    ViewerResult,
)
from server.viewer.proxy import proxy_path

router = APIRouter(prefix="/viewer", tags=["viewer"])


def _bridge(request: Request) -> Any:
    viewer = getattr(getattr(request.app.state, "labeling", None), "viewer", None)
    if viewer is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the viser viewer is not running (KNOTLAB_VISER=0)")
    return viewer


@router.get("", summary="The viser URL to embed for an execution", response_model=ViewerInfo,
            description="A path on this app (`/viser/...`): the page embeds it in an iframe; its websocket "
            "is checked for access, for this view's capability (in the path) and for the page's Origin.",
            responses=error_responses(404, 422))
def get_viewer(
    request: Request,
    settings: SettingsDep,
    session: SessionDep,
    execution: Annotated[RowId | None, Query(description="The execution the page shows.")] = None,
    view: Annotated[str | None, Query(description="A key naming this page's view (default: a new random one).",
                                      pattern=VIEW_KEY_PATTERN)] = None,
) -> ViewerInfo:
    viewer = getattr(getattr(request.app.state, "labeling", None), "viewer", None)
    if viewer is None:
        return ViewerInfo(enabled=False, port=None, url=None, execution_id=execution, view_key=None, clients=[])
    if execution is not None and session.get(Execution, execution) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"execution {execution} not found")
    key = view or secrets.token_urlsafe(9).replace("-", "_")
    url = proxy_path(settings, execution, key) if execution is not None else None
    return ViewerInfo(enabled=True, port=viewer.port, url=url, execution_id=execution, view_key=key,
                      clients=viewer.clients())


@router.get("/clients", summary="Connected viser clients and what they show")
def list_clients(request: Request) -> list[dict[str, Any]]:
    return _bridge(request).clients()


@router.post("/bind", summary="Show an execution in a viser client, or in the clients of a view key",
             response_model=ViewerResult, responses=error_responses(404, 422))
def bind(body: BindRequest, request: Request, session: SessionDep) -> ViewerResult:
    if session.get(Execution, body.execution_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"execution {body.execution_id} not found")
    bridge = _bridge(request)
    if body.view_key is not None:
        n = bridge.bind_view(body.view_key, body.execution_id)
        if not n:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no viser client of view {body.view_key} is connected")
        return ViewerResult(n_clients=n)
    assert body.client_id is not None
    if not bridge.bind(body.client_id, body.execution_id):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no viser client {body.client_id} is connected")
    return ViewerResult(n_clients=1)


@router.post("/play", summary="Animate a candidate's replay (real speed) in the viewers of an execution",
             description="In the client `client_id`, the clients of `view_key`, or else every client showing "
             "`execution_id`; 404 if there is none.",
             response_model=ViewerResult, responses=error_responses(404, 409, 422))
def play(body: PlayRequest, request: Request) -> ViewerResult:
    n = _bridge(request).play(execution_id=body.execution_id, step=body.step, segment=body.segment,
                              client_id=body.client_id, view_key=body.view_key)
    if not n:
        client = "" if body.client_id is None else f" {body.client_id}"
        view = "" if body.view_key is None else f" of view {body.view_key}"
        where = " is connected" if client or view else f" shows execution {body.execution_id}"
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no viser client{client}{view}{where}")
    return ViewerResult(n_clients=n)


@router.post("/control", summary="Pause, resume or seek the replay", response_model=ViewerResult,
             responses=error_responses(422))
def control(body: ControlRequest, request: Request) -> ViewerResult:
    n = _bridge(request).control(action=body.action, frame=body.frame, client_id=body.client_id,
                                 view_key=body.view_key, execution_id=body.execution_id)
    return ViewerResult(n_clients=n)


@router.post("/layers", summary="Show or hide the expert's layers (clouds, warped gripper paths) in a view",
             description="In the client `client_id` or the clients of `view_key` (exactly one); the choice "
             "stays with the view key for what it draws next. 404 if no such client is connected.",
             response_model=LayersResult, responses=error_responses(404, 422))
def set_layers(body: LayersRequest, request: Request) -> LayersResult:
    bridge = _bridge(request)
    chosen = {name: shown for name, shown in body.layers.model_dump().items() if shown is not None}
    views = bridge.set_layers(chosen, client_id=body.client_id, view_key=body.view_key)
    if not views:
        where = f"client {body.client_id}" if body.client_id is not None else f"client of view {body.view_key}"
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no viser {where} is connected")
    return LayersResult(n_clients=len(views), n_drawn=sum(v.drawn for v in views), visible=bridge.visible(views[0]))
