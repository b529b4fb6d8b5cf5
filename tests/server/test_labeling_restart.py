"""SIGKILL a real uvicorn server while candidates simulate: after a restart no label is lost, the
execution resumes at its step, and the interrupted simulations are queued again (never shown as
done without a result)."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import httpx
import pytest

from tests.server.test_restart import Server
from tests.tiny_library import SEGMENTS

ALICE = {"X-Knotlab-Labeler": "alice"}


def _current(api: httpx.Client, eid: int) -> dict:
    return api.get(f"/api/executions/{eid}/current").json()


def _wait(api: httpx.Client, eid: int, predicate, timeout: float = 120) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while True:
        current = _current(api, eid)
        if predicate(current):
            return current
        assert time.monotonic() < deadline, current["progress"]
        time.sleep(0.1)


@pytest.fixture
def lab_server(tmp_path: Path, tiny_library: Path):  # type: ignore[no-untyped-def]
    server = Server(f"sqlite:///{tmp_path / 'restart.db'}", tmp_path / "server.log")
    server.env.update({"KNOTLAB_LIBRARY_PATHS": f"overhand={tiny_library}", "KNOTLAB_AUTO_SIMULATE": "0",
                       "KNOTLAB_VISER_PORT": "0"})
    yield server
    if server.process is not None and server.process.poll() is None:
        server.process.kill()
        server.process.wait(10)


@pytest.mark.slow  # 50 s: two server starts and real simulations; CI's slow suite keeps it
def test_sigkill_during_labeling(lab_server: Server) -> None:
    lab_server.start()
    with httpx.Client(base_url=lab_server.url, timeout=30) as api:
        assert api.post("/api/labelers", json={"name": "alice"}).status_code == 201
        eid = api.post("/api/executions", json={"task": "overhand", "initial_state_from": "library_start",
                                                "start_segment": SEGMENTS[0]}, headers=ALICE).json()["id"]
        api.post(f"/api/executions/{eid}/steps/0/simulate", json={"segments": [SEGMENTS[0]]}, headers=ALICE)
        _wait(api, eid, lambda c: c["candidates"][0]["status"] == "done")
        assert api.post(f"/api/executions/{eid}/commit", json={"step": 0, "segment": SEGMENTS[0]},
                        headers=ALICE).status_code == 200
        api.post(f"/api/executions/{eid}/steps/1/simulate", json={"segments": [SEGMENTS[1]]}, headers=ALICE)
        _wait(api, eid, lambda c: c["progress"]["running"] == 1)
    lab_server.kill(signal.SIGKILL)

    lab_server.start()
    with httpx.Client(base_url=lab_server.url, timeout=30) as api:
        current = _current(api, eid)
        assert current["status"] == "in_progress" and current["step"] == 1 and current["n_committed"] == 1
        execution = api.get(f"/api/executions/{eid}").json()
        assert execution["steps"][0]["action"] == SEGMENTS[0] and execution["steps"][0]["labeler"] == "alice"
        interrupted = next(c for c in current["candidates"] if c["segment"] == SEGMENTS[1])
        assert interrupted["status"] in ("queued", "running")  # re-queued, not lost, not "done"
        assert all(c["has_replay"] or c["failure_cause"] for c in current["candidates"] if c["status"] == "done")
        current = _wait(api, eid, lambda c: next(x for x in c["candidates"] if x["segment"] == SEGMENTS[1])[
            "status"] == "done")
        assert api.post(f"/api/executions/{eid}/commit", json={"step": 1, "segment": SEGMENTS[1]},
                        headers=ALICE).json()["step"] == 2
        viewer = api.get(f"/api/viewer?execution={eid}").json()
        assert viewer["enabled"] and api.get(viewer["url"]).status_code == 200  # viser through the app's proxy
    lab_server.kill(signal.SIGTERM)
    assert "1 candidate simulations were running when the server stopped" in lab_server.log_path.read_text()
