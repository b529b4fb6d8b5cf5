"""The expert's layers in the 3-D view (issue 20): the chosen candidate's demo cloud, the current cloud,
the demo cloud warped onto the current rope and the warped gripper paths, toggled through
POST /api/viewer/layers; and the camera framing the rope when a view shows a state."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from concurrent.futures import CancelledError, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
from fastapi.testclient import TestClient
from scipy.spatial import cKDTree

from server.labeling.task_info import task_info
from server.viewer.bridge import ClientView
from server.viewer.layers import CandidateLayers, LayerCache, LayerName
from server.viewer.proxy import proxy_path
from server.viewer.scene import GRIPPER_COLORS, rope_camera
from tests.server.conftest import ClientFactory, labeling_settings, wait_for_candidates
from tests.server.test_viewer import ALICE, LOCAL_ORIGIN, camera_message, fake_replay
from tests.tiny_library import SEGMENTS

FAR = SEGMENTS[3]  # its demo rope (after three motions) is far from the straight start rope


def wait_until(condition: Any, what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


@contextlib.contextmanager
def connected_view(client: TestClient, execution_id: int, view_key: str) -> Iterator[ClientView]:
    """A viser client of ``view_key`` connected through the app's proxy, as the page's iframe connects."""
    app: Any = client.app
    path = proxy_path(app.state.settings, execution_id, view_key)
    bridge = app.state.labeling.viewer
    # (CancelledError on exit: the TestClient's race with the proxy closing upstream, see test_viewer.py)
    with contextlib.suppress(CancelledError), \
            client.websocket_connect("ws://127.0.0.1:8000" + path.rstrip("/"),
                                     subprotocols=[f"viser-v{viser.__version__}"],
                                     headers={"origin": LOCAL_ORIGIN}) as ws:
        ws.receive_bytes()
        ws.send_bytes(camera_message())
        wait_until(lambda: any(c["view_key"] == view_key and c["drawn"] for c in bridge.clients()),
                   "the proxied viser client did not connect and draw the state", timeout=15)
        client_id = next(c["client_id"] for c in bridge.clients() if c["view_key"] == view_key)
        view = bridge.view(client_id)
        assert view is not None
        yield view


def start_execution(client: TestClient) -> int:
    client.post("/api/labelers", json={"name": "alice"})
    started = client.post("/api/executions", json={"task": "overhand", "initial_state_from": "library_start"},
                          headers=ALICE)
    assert started.status_code == 201, started.text
    return int(started.json()["id"])


def points_of(view: ClientView, layer: LayerName) -> np.ndarray:
    return np.asarray(view.layer_handles[layer][0].points, np.float64)


def in_view_fraction(nodes_k3: np.ndarray, position: np.ndarray, look_at: np.ndarray, fov: float,
                     aspect: float) -> tuple[float, float]:
    """Where the nodes land on a pinhole camera: the largest |x| and |y| in units of the half-frame."""
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = nodes_k3 - position
    depth = rel @ forward
    assert np.all(depth > 0), "rope behind the camera"
    half_h = np.tan(fov / 2)
    x = np.abs(rel @ right / depth) / (half_h * aspect)
    y = np.abs(rel @ up / depth) / half_h
    return float(x.max()), float(y.max())


@pytest.mark.parametrize("aspect", [640 / 480, 0.6])
def test_rope_camera_fills_the_view_from_the_robot_side(aspect: float) -> None:
    fov = 1.0
    straight = np.linspace([-0.5, 0.1, 0.005], [0.4, 0.15, 0.005], 71)
    loop = np.c_[0.15 * np.cos(np.linspace(0, 5, 71)), 0.1 + 0.15 * np.sin(np.linspace(0, 5, 71)), np.full(71, 0.005)]
    for nodes in (straight, loop):
        position, look_at = rope_camera(nodes, fov=fov, aspect=aspect)
        assert position[1] < look_at[1] and position[2] > look_at[2] + 0.1  # from the robot's side, above
        x, y = in_view_fraction(nodes, position, look_at, fov, aspect)
        assert max(x, y) <= 1.0, "part of the rope is out of view"
        assert max(x, y) > 0.75, f"the rope fills only {max(x, y):.0%} of the view"


def test_layers_warp_toggle_and_framing(make_client: ClientFactory, tiny_library: Path, db_url: str) -> None:
    client = make_client(**labeling_settings(tiny_library))
    eid = start_execution(client)
    fake_replay(db_url, eid, segment=FAR)  # a replay to play; the layers come from the real registration
    current = client.get(f"/api/executions/{eid}/current").json()
    nodes, cloud = np.asarray(current["state"]["nodes"]), np.asarray(current["state"]["cloud"])

    with connected_view(client, eid, "tab1") as view:
        # Bound on connect: the camera frames this rope, not the whole table.
        camera = view.client.camera
        assert np.linalg.norm(camera.look_at - 0.5 * (nodes.min(0) + nodes.max(0))) < 1e-6
        x, y = in_view_fraction(nodes, camera.position, camera.look_at, camera.fov, 640 / 480)
        assert 0.75 < max(x, y) <= 1.0

        answer = client.post("/api/viewer/layers", json={"view_key": "tab1"})
        assert answer.status_code == 200, answer.text
        assert answer.json() == {"n_clients": 1, "n_drawn": 1, "visible": {
            "current_cloud": True, "demo_cloud": False, "warped_cloud": False, "warped_paths": True}}

        assert client.post("/api/viewer/play", json={"execution_id": eid, "step": 0, "segment": FAR,
                                                     "view_key": "tab1"}).status_code == 200
        assert view.player is not None
        rope = view.player.handles["rope"]  # a tube of the rope's real thickness
        assert rope.thickness == pytest.approx(2 * task_info("overhand").rope.radius)
        assert rope.thickness_units == "world"
        wait_until(lambda: "warped_paths" in view.layer_handles, "the candidate's layers were never drawn")
        demo, warped = points_of(view, "demo_cloud"), points_of(view, "warped_cloud")
        assert np.allclose(points_of(view, "current_cloud"), cloud, atol=1e-3)  # (viser sends float16)
        near = cKDTree(cloud)
        assert np.percentile(near.query(warped)[0], 90) < 0.02  # the warp puts the demo rope on this one
        assert np.percentile(near.query(demo)[0], 90) > 0.05  # the demo's own rope lies elsewhere
        paths = view.layer_handles["warped_paths"]
        assert len(paths) == 2
        for g, path in enumerate(paths):
            assert np.asarray(path.points).shape[1:] == (2, 3)
            assert tuple(np.asarray(path.colors).reshape(-1, 3)[0]) == GRIPPER_COLORS[g]
        visibility = {name: [h.visible for h in handles] for name, handles in view.layer_handles.items()}
        assert visibility == {"current_cloud": [True], "demo_cloud": [False], "warped_cloud": [False],
                              "warped_paths": [True, True]}

        toggled = client.post("/api/viewer/layers", json={"view_key": "tab1", "layers": {
            "demo_cloud": True, "warped_cloud": True, "warped_paths": False}})
        assert toggled.status_code == 200 and toggled.json()["visible"] == {
            "current_cloud": True, "demo_cloud": True, "warped_cloud": True, "warped_paths": False}
        assert view.layer_handles["demo_cloud"][0].visible and view.layer_handles["warped_cloud"][0].visible
        assert not any(h.visible for h in view.layer_handles["warped_paths"])
        hidden = client.post("/api/viewer/layers", json={"client_id": view.client.client_id,
                                                         "layers": {"current_cloud": False}})
        assert hidden.status_code == 200 and not view.layer_handles["current_cloud"][0].visible

        # The choice stays with the view: the next replay (cached warp) draws its layers with it.
        previous = view.layer_handles["demo_cloud"][0]
        client.post("/api/viewer/play", json={"execution_id": eid, "step": 0, "segment": FAR, "view_key": "tab1"})
        wait_until(lambda: "warped_paths" in view.layer_handles and view.layer_handles["demo_cloud"][0] is not previous,
                   "the replayed candidate's layers were not drawn again")
        assert view.layer_handles["demo_cloud"][0].visible and not view.layer_handles["current_cloud"][0].visible
        assert not any(h.visible for h in view.layer_handles["warped_paths"])


BAD_LAYER_REQUESTS = [
    ({"view_key": "tab1", "layers": {"bogus": True}}, "bogus"),
    ({"view_key": "tab1", "layers": {"demo_cloud": "yes"}}, "demo_cloud"),
    ({"view_key": "tab1", "layers": ["demo_cloud"]}, "layers"),
    ({"layers": {"demo_cloud": True}}, "exactly one"),
    ({"view_key": "tab1", "client_id": 1, "layers": {}}, "exactly one"),
    ({"view_key": "no spaces!"}, "view_key"),
    ({"view_key": "tab1", "extra": 1}, "extra"),
]


def test_bad_layer_requests_are_4xx_with_a_message(make_client: ClientFactory, tiny_library: Path) -> None:
    client = make_client(**labeling_settings(tiny_library))
    for body, mentioned in BAD_LAYER_REQUESTS:
        answer = client.post("/api/viewer/layers", json=body)
        assert answer.status_code == 422, (body, answer.text)
        assert mentioned in answer.text, (body, answer.text)
    not_json = client.post("/api/viewer/layers", content=b"{not json", headers={"content-type": "application/json"})
    assert not_json.status_code == 400 and not_json.json()["detail"]
    non_finite = client.post("/api/viewer/layers", content=b'{"view_key": "tab1", "layers": {"demo_cloud": NaN}}',
                             headers={"content-type": "application/json"})
    assert non_finite.status_code == 422 and "demo_cloud" in non_finite.text
    for target in ({"view_key": "nobody"}, {"client_id": 12345}, {"client_id": 2**80}):
        answer = client.post("/api/viewer/layers", json=target)
        assert answer.status_code == 404 and "connected" in answer.json()["detail"]


@pytest.mark.slow
def test_warped_paths_are_what_the_simulation_executed(make_client: ClientFactory, tiny_library: Path) -> None:
    """Real simulation of the best candidate: its replay's gripper positions lie on the warped paths."""
    client = make_client(**labeling_settings(tiny_library, sim_workers=1))
    eid = start_execution(client)
    first = client.get(f"/api/executions/{eid}/current").json()["candidates"][0]["segment"]
    assert client.post(f"/api/executions/{eid}/steps/0/simulate", json={"segments": [first]},
                       headers=ALICE).status_code == 200
    wait_for_candidates(client, eid, {first}, timeout=300)
    replay = client.get(f"/api/executions/{eid}/steps/0/candidates/{first}/replay").json()
    with connected_view(client, eid, "tab1") as view:
        client.post("/api/viewer/play", json={"execution_id": eid, "step": 0, "segment": first, "view_key": "tab1"})
        wait_until(lambda: "warped_paths" in view.layer_handles, "the candidate's layers were never drawn")
        action = slice(0, replay["pull_from"] or replay["n_frames"])
        hmats = np.asarray(replay["gripper_hmats"])[action]
        for g, path in enumerate(view.layer_handles["warped_paths"]):
            points = np.asarray(path.points, np.float64).reshape(-1, 3)
            distance = cKDTree(points).query(hmats[:, g, :3, 3])[0]
            assert distance.max() < 2e-3, f"gripper {g} left its warped path by {distance.max():.4f} m"


def test_the_layer_cache_computes_a_key_once_and_keeps_the_newest() -> None:
    calls: list[str] = []
    gate = threading.Event()

    def compute(name: str) -> CandidateLayers:
        calls.append(name)
        gate.wait(5)
        empty = np.zeros((0, 3))
        return CandidateLayers(name, empty, empty, (empty, empty))

    cache = LayerCache(size=2)
    key = (1, 0, "a", "sha")
    with ThreadPoolExecutor(2) as pool:
        first, second = (pool.submit(cache.get, key, lambda: compute("a")) for _ in range(2))
        time.sleep(0.2)
        gate.set()
        assert first.result() is second.result() and calls == ["a"]  # asked twice at once, computed once
    for name in ("b", "c"):
        cache.get((1, 0, name, "sha"), lambda name=name: compute(name))  # type: ignore[misc]
    assert key not in cache and (1, 0, "c", "sha") in cache and calls == ["a", "b", "c"]
