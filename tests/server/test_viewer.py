"""The viser bridge: started with the app, its URL reachable, a client bound to an execution through
the app's proxy (websocket), and a replay played in that client's scene."""

from __future__ import annotations

import contextlib
import time
from concurrent.futures import CancelledError
from pathlib import Path

import httpx
import numpy as np
import viser
from sqlalchemy import create_engine, update

from db.models import Candidate, CandidateStatus
from db.session import create_session_factory
from server.viewer.bridge import connection_path
from tests.server.conftest import ClientFactory, labeling_settings
from tests.tiny_library import SEGMENTS

ALICE = {"X-Knotlab-Labeler": "alice"}
LOCAL_ORIGIN = "http://127.0.0.1:8000"  # the app's own pages, as the browser names them (Origin, Host)


def camera_message() -> bytes:
    """What a browser's viser client sends first (viser counts a client as connected after it): the
    ``ViewerCameraMessage`` of viser's wire protocol (its client's ``src/WebsocketMessages.ts``), msgpack."""
    import msgspec.msgpack

    message = {"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (0.0, -1.0, 1.0), "fov": 1.0,
               "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640, "look_at": (0.0, 0.0, 0.0),
               "up_direction": (0.0, 0.0, 1.0)}
    return msgspec.msgpack.encode(message)


def fake_replay(db_url: str, execution_id: int, segment: str = SEGMENTS[0]) -> None:
    """A short replay for a candidate, the first by default (the viewer is tested, not the simulator)."""
    t = 5
    rope = np.repeat(np.linspace([-0.7, 0, 0.005], [0.7, 0, 0.005], 71)[None], t, axis=0).astype(np.float32)
    hmats = np.repeat(np.eye(4)[None, None], t, axis=0).repeat(2, axis=1).astype(np.float32)
    hmats[:, 0, 0, 3] = np.linspace(-0.2, 0.2, t)
    factory = create_session_factory(create_engine(db_url))
    with factory() as session:
        session.execute(update(Candidate).where(Candidate.segment_name == segment).values(
            sim_status=CandidateStatus.DONE, knot_type="unknot", n_crossings=0, replay_rope=rope,
            replay_grippers=hmats, replay_opening=np.full((t, 2), 0.02, np.float32),
            replay_time=np.linspace(0, 0.4, t).astype(np.float32)))
        session.commit()


def test_viewer_bind_proxy_and_play(make_client: ClientFactory, tiny_library: Path, db_url: str) -> None:
    client = make_client(**labeling_settings(tiny_library))
    client.post("/api/labelers", json={"name": "alice"})
    eid = client.post("/api/executions", json={"task": "overhand", "initial_state_from": "library_start"},
                      headers=ALICE).json()["id"]
    fake_replay(db_url, eid)
    bridge = client.app.state.labeling.viewer

    info = client.get(f"/api/viewer?execution={eid}&view=tab1").json()
    assert info["enabled"] and info["port"] == bridge.port
    from server.viewer.proxy import proxy_path

    path = proxy_path(client.app.state.settings, eid, "tab1")
    assert info["url"] == path  # always through the app: never viser's own port
    index = httpx.get(f"http://127.0.0.1:{info['port']}/", timeout=10)
    assert index.status_code == 200 and "<html" in index.text.lower()  # (its static client only)

    # Through the app: the page, then the websocket, named by a signed path.
    page = client.get(path)
    assert page.status_code == 200 and "<html" in page.text.lower()
    assert client.get(path.replace("/tab1/", "/tab2/")).status_code == 403
    assert info["clients"] == []
    # Starlette's TestClient cancels a websocket handler still closing its upstream when the block exits,
    # and reports that as CancelledError: a test-harness race, not a proxy error (asserted inside).
    with contextlib.suppress(CancelledError), \
            client.websocket_connect("ws://127.0.0.1:8000" + path.rstrip("/"),
                                     subprotocols=[f"viser-v{viser.__version__}"],
                                     headers={"origin": LOCAL_ORIGIN}) as ws:
        ws.receive_bytes()  # viser's first messages
        ws.send_bytes(camera_message())
        deadline = time.monotonic() + 10
        while not (clients := client.get("/api/viewer/clients").json()):
            assert time.monotonic() < deadline, "the proxied viser client did not connect"
            time.sleep(0.05)
        assert clients[0]["execution_id"] == eid and clients[0]["view_key"] == "tab1"
        client_id = clients[0]["client_id"]
        assert connection_path(bridge.server, client_id) == bridge.upstream_path(eid, "tab1")

        played = client.post("/api/viewer/play", json={"execution_id": eid, "step": 0, "segment": SEGMENTS[0],
                                                        "view_key": "tab1"})
        assert played.status_code == 200 and played.json() == {"n_clients": 1}
        view = bridge.view(client_id)
        assert view is not None
        assert {"rope", "grippers"} <= set(view.player.handles)
        assert set(view.gui) == {"label"}  # the page has the timeline: no second slider / play button
        time.sleep(0.6)  # the 0.4 s replay plays at real speed to its end
        assert not view.player.playing and view.player.t == view.player.duration
        assert np.allclose(view.player.handles["grippers"][0]["frame"].position, [0.2, 0, 0], atol=1e-6)
        seek = client.post("/api/viewer/control", json={"action": "seek", "frame": 0, "view_key": "tab1"})
        assert seek.json() == {"n_clients": 1} and view.player.t == 0.0 and not view.player.playing
        # A redraw (the execution changed) that comes after a replay started takes the replay with it,
        # so a control then finds no player rather than the replay's removed handles (was a 500).
        bridge._redraw(view)
        assert view.player is None
        paused = client.post("/api/viewer/control", json={"action": "pause", "view_key": "tab1"})
        assert paused.status_code == 200 and paused.json() == {"n_clients": 0}
        client.post("/api/viewer/play", json={"execution_id": eid, "step": 0, "segment": SEGMENTS[0],
                                              "view_key": "tab1"})
        assert client.post("/api/viewer/play", json={"execution_id": eid, "step": 0, "segment": SEGMENTS[1],
                                                     "view_key": "tab1"}).status_code == 409  # not simulated
        assert client.post("/api/viewer/bind", json={"client_id": 999, "execution_id": eid}).status_code == 404

        # The page moves on to another execution: its viser view is rebound, not reloaded.
        client.post(f"/api/executions/{eid}/skip", headers=ALICE)
        eid2 = client.post("/api/executions", json={"task": "overhand", "initial_state_from": "library_start"},
                           headers=ALICE).json()["id"]
        rebound = client.post("/api/viewer/bind", json={"view_key": "tab1", "execution_id": eid2})
        assert rebound.status_code == 200 and rebound.json() == {"n_clients": 1}
        assert client.get("/api/viewer/clients").json()[0]["execution_id"] == eid2 and view.player is None
        assert client.post("/api/viewer/bind", json={"view_key": "tab9", "execution_id": eid2}).status_code == 404
        both = client.post("/api/viewer/bind", json={"view_key": "tab1", "client_id": client_id, "execution_id": eid2})
        assert both.status_code == 422
