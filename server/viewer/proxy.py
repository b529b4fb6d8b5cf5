"""viser through the app's own origin: ``/viser/{execution}/{view}/{sig}/...`` (HTTP) and the
websocket at ``/viser/{execution}/{view}/{sig}``, forwarded to the local viser port.

viser checks no Origin and has no authentication, so it is bound to 127.0.0.1 and shows an execution
only to a connection on the bridge's secret path (``ViewerBridge.upstream_path``), which only this
proxy knows. Pages reach viser only here, and every request is checked three ways:
- access, as for the API (``server.access.check_access``: the session cookie or Bearer token in
  token mode, a loopback client otherwise);
- ``sig``, an HMAC of ``{execution}/{view}`` keyed by the access token (or, without one, by a
  per-process secret): the per-view capability the token-checked ``GET /api/viewer`` hands out;
- the websocket's Origin: only the app's own pages (``server.access.origin_allowed``), so a page of
  another site in the labeller's browser cannot open the scene.
The viser page derives its websocket URL from the page URL, so the page at ``.../{sig}/`` connects
to ``.../{sig}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
import secrets
from typing import Any

import httpx
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect, status
from fastapi.responses import Response
from starlette.requests import HTTPConnection

from server.access import SESSION_COOKIE, AccessError, Unauthenticated, check_access, origin_allowed
from server.settings import Settings

log = logging.getLogger(__name__)

router = APIRouter(prefix="/viser", include_in_schema=False)
_PROCESS_SECRET = secrets.token_bytes(32)
_HOP_HEADERS = {"connection", "keep-alive", "transfer-encoding", "upgrade", "content-length", "content-encoding"}


def signature(settings: Settings, execution_id: int, view_key: str) -> str:
    key = settings.token.encode() if settings.token else _PROCESS_SECRET
    return hmac.new(key, f"{execution_id}/{view_key}".encode(), hashlib.sha256).hexdigest()[:32]


def proxy_path(settings: Settings, execution_id: int, view_key: str) -> str:
    return f"/viser/{execution_id}/{view_key}/{signature(settings, execution_id, view_key)}/"


class CapabilityError(AccessError):
    """The path's signature does not match its execution and view."""


def _bearer(connection: HTTPConnection) -> str | None:
    scheme, _, credentials = connection.headers.get("authorization", "").partition(" ")
    return credentials.strip() or None if scheme.lower() == "bearer" else None


def check_request(settings: Settings, connection: HTTPConnection, execution_id: int, view_key: str, sig: str) -> None:
    """Access, then the capability; raises ``server.access`` errors (``CapabilityError`` for a bad sig)."""
    check_access(settings, client_host=connection.client.host if connection.client else None,
                 host_header=connection.headers.get("host"), bearer=_bearer(connection),
                 cookie=connection.cookies.get(SESSION_COOKIE))
    if not hmac.compare_digest(sig, signature(settings, execution_id, view_key)):
        raise CapabilityError("invalid viewer capability: ask GET /api/viewer for this view's URL")


def _bridge(app: Any) -> Any:
    viewer = getattr(getattr(app.state, "labeling", None), "viewer", None)
    if viewer is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the viser viewer is not running")
    return viewer


@router.get("/{execution_id}/{view_key}/{sig}/{path:path}")
async def proxy_http(execution_id: int, view_key: str, sig: str, path: str, request: Request) -> Response:
    try:
        check_request(request.app.state.settings, request, execution_id, view_key, sig)
    except Unauthenticated as error:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, error.message) from None
    except AccessError as error:
        raise HTTPException(status.HTTP_403_FORBIDDEN, error.message) from None
    port = int(_bridge(request.app).port)
    async with httpx.AsyncClient(timeout=30) as client:
        upstream = await client.get(f"http://127.0.0.1:{port}/{path}", params=request.query_params)
    headers = {k: v for k, v in upstream.headers.items() if k.lower() not in _HOP_HEADERS}
    return Response(upstream.content, status_code=upstream.status_code, headers=headers)


@router.websocket("/{execution_id}/{view_key}/{sig}")
async def proxy_websocket(websocket: WebSocket, execution_id: int, view_key: str, sig: str) -> None:
    settings: Settings = websocket.app.state.settings
    try:
        check_request(settings, websocket, execution_id, view_key, sig)
        if not origin_allowed(settings, websocket.headers.get("origin"), websocket.headers.get("host")):
            raise AccessError(f"websocket from a foreign origin {websocket.headers.get('origin')!r} refused")
    except AccessError as error:
        log.warning("viser proxy: %s", error.message)
        await websocket.close(code=1008, reason=error.message[:120])  # before accept: an HTTP 403
        return
    bridge = getattr(getattr(websocket.app.state, "labeling", None), "viewer", None)
    if bridge is None:
        await websocket.close(code=1011, reason="the viser viewer is not running")
        return
    port = int(bridge.port)
    subprotocols = [p.strip() for p in websocket.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    upstream_url = f"ws://127.0.0.1:{port}{bridge.upstream_path(execution_id, view_key)}"
    try:
        upstream = await websockets.connect(upstream_url, subprotocols=subprotocols or None,  # type: ignore[arg-type]
                                            max_size=None, compression=None, open_timeout=10)
    except (OSError, websockets.WebSocketException) as error:
        log.warning("viser proxy: cannot reach viser on port %d: %s", port, error)  # (the path is a secret)
        await websocket.close(code=1011)
        return
    await websocket.accept(subprotocol=upstream.subprotocol)

    async def browser_to_viser() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    async def viser_to_browser() -> None:
        async for data in upstream:
            if isinstance(data, bytes):
                await websocket.send_bytes(data)
            else:
                await websocket.send_text(data)

    tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except WebSocketDisconnect:
        pass
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        # viser may not answer the closing handshake promptly: never let a gone page hold the handler.
        with contextlib.suppress(TimeoutError, websockets.WebSocketException, OSError):
            await asyncio.wait_for(upstream.close(), timeout=2.0)
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):  # the page may be gone already
            await websocket.close()
