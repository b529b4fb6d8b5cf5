"""Who can see an execution's 3-D scene (issue 20): viser listens on 127.0.0.1 with no checks of its
own, so a client that connects to its port directly is shown nothing (the bridge binds only the
proxy's secret path); the app's proxy answers only with access (a loopback client, or the session
cookie / Bearer token in token mode), the view's capability and an Origin of the app itself."""

from __future__ import annotations

import contextlib
import time
from concurrent.futures import CancelledError
from typing import Any

import pytest
import viser
import websockets.sync.client
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.access import SESSION_COOKIE
from server.viewer.proxy import proxy_path
from tests.db.sample_data import populate
from tests.server.conftest import ClientFactory
from tests.server.test_viewer import camera_message

TOKEN = "s3cret-token-123"
APP = "127.0.0.1:8000"  # the app's address as its pages' browser names it (Host, Origin)
SUBPROTOCOLS = [f"viser-v{viser.__version__}"]


def _app(make_client: ClientFactory, **settings: Any) -> tuple[TestClient, int]:
    """An app with viser and the sample rows (no library: nothing simulates); an execution id."""
    client = make_client(library_paths=(), prepare_ahead=False, auto_simulate=0, sim_workers=1, **settings)
    with client.app.state.session_factory() as session:
        executions = populate(session).executions
    return client, executions[0]


def _wait_for_client(client: TestClient, n: int, timeout: float = 15.0) -> list[dict[str, Any]]:
    bridge = client.app.state.labeling.viewer
    deadline = time.monotonic() + timeout
    while len(clients := bridge.clients()) < n:
        assert time.monotonic() < deadline, f"{n} viser clients did not connect: {clients}"
        time.sleep(0.05)
    return clients


def _connect_direct(port: int, path: str) -> Any:
    """A websocket straight to viser's port (as any local process, or a page of any site, can open)."""
    ws = websockets.sync.client.connect(f"ws://127.0.0.1:{port}{path}", subprotocols=SUBPROTOCOLS,  # type: ignore[list-item]
                                        max_size=None, open_timeout=10)
    ws.recv(timeout=10)
    ws.send(camera_message())
    return ws


def test_viser_port_shows_no_execution_without_the_bridge_secret(make_client: ClientFactory) -> None:
    client, eid = _app(make_client)
    bridge = client.app.state.labeling.viewer
    outer_sig = proxy_path(client.app.state.settings, eid, "tab1").rstrip("/").rsplit("/", 1)[1]
    refused = [f"/knotlab/e/{eid}/tab1",  # the issue's: any path naming the execution
               f"/knotlab/e/{eid}/tab1/{outer_sig}",  # the capability a page holds is not the bridge's secret
               f"/knotlab/e/{eid}/tab1/{'0' * 64}",
               bridge.upstream_path(eid, "tab1").replace(f"/e/{eid}/", f"/e/{eid + 1}/")]  # another execution's
    sockets = []
    try:
        for n, path in enumerate(refused, start=1):
            sockets.append(_connect_direct(bridge.port, path))
            clients = _wait_for_client(client, n)
            assert all(c["execution_id"] is None and c["view_key"] is None for c in clients), (path, clients)
        # Nor can the API bind such a client to an execution, or play anything there.
        rogue = clients[0]["client_id"]
        assert client.post("/api/viewer/bind", json={"client_id": rogue, "execution_id": eid}).status_code == 404
        assert all(c["execution_id"] is None for c in bridge.clients())
        played = client.post("/api/viewer/play",
                             json={"execution_id": eid, "step": 0, "segment": "x", "view_key": "tab1"})
        assert played.status_code in (404, 409)
        # The bridge's own path (which only the proxy knows) is bound: the check is a real one.
        sockets.append(_connect_direct(bridge.port, bridge.upstream_path(eid, "tab1")))
        clients = _wait_for_client(client, len(refused) + 1)
        assert [(c["execution_id"], c["view_key"]) for c in clients if c["execution_id"] is not None] == [(eid, "tab1")]
    finally:
        for ws in sockets:
            ws.close()


def _proxy_ws(client: TestClient, path: str, *, origin: str | None, host: str = APP) -> None:
    """Open the proxy's websocket; returns once viser's first message came through (raises if refused)."""
    headers = {"origin": origin} if origin is not None else {}
    with contextlib.suppress(CancelledError), \
            client.websocket_connect(f"ws://{host}{path.rstrip('/')}", subprotocols=SUBPROTOCOLS,
                                     headers=headers) as ws:
        assert ws.receive_bytes()


def _refused(client: TestClient, path: str, **kwargs: Any) -> str:
    with pytest.raises(WebSocketDisconnect) as refused:
        _proxy_ws(client, path, **kwargs)
    assert refused.value.code == 1008
    return str(refused.value.reason)


def test_proxy_needs_the_capability_and_an_origin_of_the_app(make_client: ClientFactory) -> None:
    client, eid = _app(make_client)
    path = proxy_path(client.app.state.settings, eid, "tab1")
    wrong = path.replace("/tab1/", "/tab2/")
    assert "capability" in _refused(client, wrong, origin=f"http://{APP}")
    assert "capability" in client.get(f"http://{APP}{wrong}").json()["detail"]
    assert "foreign origin" in _refused(client, path, origin="http://evil.example")
    _refused(client, path, origin=None)  # a browser always names it; a page-less client must too
    _refused(client, path, origin="null")  # sandboxed frames, file:// pages
    _refused(client, path, origin=f"https://{APP}.evil.example")
    # DNS rebinding: a foreign name resolved to 127.0.0.1 is same-origin with itself, yet not the app's.
    _refused(client, path, origin="http://evil.example:8000", host="evil.example:8000")
    assert client.app.state.labeling.viewer.clients() == []  # nothing reached viser
    _proxy_ws(client, path, origin=f"http://{APP}")  # the app's own page
    _proxy_ws(client, path, origin="http://localhost:8000", host="localhost:8000")


def test_proxy_in_token_mode_needs_the_session(make_client: ClientFactory) -> None:
    client, eid = _app(make_client, token=TOKEN)
    path = proxy_path(client.app.state.settings, eid, "tab1")
    assert client.get(f"http://{APP}{path}").status_code == 401
    assert "access token is required" in _refused(client, path, origin=f"http://{APP}")
    client.cookies.set(SESSION_COOKIE, "forged-value")
    assert client.get(f"http://{APP}{path}").status_code == 401
    client.cookies.clear()

    # The page's session: the token once, as a header; then the cookie carries access.
    session = client.post("/api/session", headers={"Authorization": f"Bearer {TOKEN}"})
    assert session.status_code == 200 and session.json() == {"token_required": True, "cookie": True}
    cookie = client.cookies.get(SESSION_COOKIE)
    assert cookie and TOKEN not in cookie
    client.cookies.clear()
    client.cookies.set(SESSION_COOKIE, cookie, domain="127.0.0.1")  # (TestClient's jar is per host name)
    assert client.get(f"http://{APP}{path}").status_code == 200
    _proxy_ws(client, path, origin=f"http://{APP}")
    assert "foreign origin" in _refused(client, path, origin="http://evil.example")
    # The viewer URL the API hands out carries no token.
    info = client.get(f"http://{APP}/api/viewer", params={"execution": eid, "view": "tab1"}).json()
    assert info["url"] == path and TOKEN not in info["url"]
