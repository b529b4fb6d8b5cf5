"""viser through the app's own origin: ``/viser/{execution}/{view}/{sig}/...`` (HTTP) and the
websocket at ``/viser/{execution}/{view}/{sig}``, forwarded to the local viser port.

viser checks no Origin and has no authentication, so beyond localhost it stays bound to 127.0.0.1
and pages reach it only here. ``sig`` is an HMAC of ``{execution}/{view}`` keyed by the access
token (or, without one, by a per-process secret; then only loopback clients are answered): the
token-checked ``GET /api/viewer`` hands out the URL, the browser's websocket (which cannot send an
Authorization header) carries the capability in its path. The viser page derives its websocket URL
from the page URL, so the page at ``.../{sig}/`` connects to ``.../{sig}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
import secrets

import httpx
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect, status
from fastapi.responses import Response

from server.settings import Settings, is_loopback
from server.viewer.bridge import view_path

log = logging.getLogger(__name__)

router = APIRouter(prefix="/viser", include_in_schema=False)
_PROCESS_SECRET = secrets.token_bytes(32)
_HOP_HEADERS = {"connection", "keep-alive", "transfer-encoding", "upgrade", "content-length", "content-encoding"}


def signature(settings: Settings, execution_id: int, view_key: str) -> str:
    key = settings.token.encode() if settings.token else _PROCESS_SECRET
    return hmac.new(key, f"{execution_id}/{view_key}".encode(), hashlib.sha256).hexdigest()[:32]


def proxy_path(settings: Settings, execution_id: int, view_key: str) -> str:
    return f"/viser/{execution_id}/{view_key}/{signature(settings, execution_id, view_key)}/"


def _allowed(settings: Settings, host: str | None, execution_id: int, view_key: str, sig: str) -> bool:
    if settings.token is None and (host is None or not is_loopback(host)):
        return False
    return hmac.compare_digest(sig, signature(settings, execution_id, view_key))


def _viewer_port(app: object) -> int:
    viewer = getattr(getattr(app, "state", None), "labeling", None)
    viewer = getattr(viewer, "viewer", None)
    if viewer is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the viser viewer is not running")
    return int(viewer.port)


@router.get("/{execution_id}/{view_key}/{sig}/{path:path}")
async def proxy_http(execution_id: int, view_key: str, sig: str, path: str, request: Request) -> Response:
    settings: Settings = request.app.state.settings
    if not _allowed(settings, request.client.host if request.client else None, execution_id, view_key, sig):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "invalid or missing viewer capability")
    port = _viewer_port(request.app)
    async with httpx.AsyncClient(timeout=30) as client:
        upstream = await client.get(f"http://127.0.0.1:{port}/{path}", params=request.query_params)
    headers = {k: v for k, v in upstream.headers.items() if k.lower() not in _HOP_HEADERS}
    return Response(upstream.content, status_code=upstream.status_code, headers=headers)


@router.websocket("/{execution_id}/{view_key}/{sig}")
async def proxy_websocket(websocket: WebSocket, execution_id: int, view_key: str, sig: str) -> None:
    settings: Settings = websocket.app.state.settings
    host = websocket.client.host if websocket.client else None
    if not _allowed(settings, host, execution_id, view_key, sig):
        await websocket.close(code=1008)
        return
    port = _viewer_port(websocket.app)
    subprotocols = [p.strip() for p in websocket.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    upstream_url = f"ws://127.0.0.1:{port}{view_path(execution_id, view_key)}"
    try:
        upstream = await websockets.connect(upstream_url, subprotocols=subprotocols or None,  # type: ignore[arg-type]
                                            max_size=None, compression=None, open_timeout=10)
    except (OSError, websockets.WebSocketException) as error:
        log.warning("viser proxy: cannot reach %s: %s", upstream_url, error)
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
        with contextlib.suppress(RuntimeError):
            await websocket.close()
