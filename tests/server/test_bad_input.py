"""Bad input gets a clear 4xx with a message, never a 5xx (issue 20): ids and paging beyond SQLite's
64-bit integers, NaN / Infinity in JSON bodies, an unknown export task, a replay played to no viewer.
After each bad request the same client is served normally."""

from __future__ import annotations

import http.client
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from httpx import Response
from sqlalchemy import update

from db.models import Candidate, CandidateStatus, Step, StepReview
from server.app import create_app
from server.settings import Settings
from tests.db.sample_data import SEGMENTS, populate
from tests.server.conftest import FAST_JOBS, ClientFactory

BIG = 2**70  # beyond SQLite's INTEGER (64-bit signed)
DB_MAX = 2**63 - 1
ALICE = {"X-Knotlab-Labeler": "alice"}  # created by populate()


@pytest.fixture
def sample(make_client: ClientFactory) -> tuple[TestClient, list[int]]:
    """An app with the sample rows and a viser viewer, but no library: nothing can simulate."""
    client = make_client(library_paths=(), prepare_ahead=False, auto_simulate=0, sim_workers=1)
    with client.app.state.session_factory() as session:
        executions = populate(session).executions
    return client, executions


def _request(client: TestClient, method: str, url: str, body: Any = None) -> Response:
    if isinstance(body, str):  # raw JSON text (NaN / Infinity literals, which httpx will not encode)
        return client.request(method, url, content=body.encode(), headers={**ALICE, "Content-Type": "application/json"})
    return client.request(method, url, json=body, headers=ALICE)


def _assert_clear_4xx(response: Response, *words: str) -> str:
    what = f"{response.request.method} {response.request.url}"
    assert 400 <= response.status_code < 500, f"{what}: {response.status_code} {response.text[:300]}"
    detail = response.json()["detail"]
    assert isinstance(detail, str) and detail, f"{what}: {response.text[:300]}"
    for word in words:
        assert word in detail, f"{what}: {word!r} not in {detail!r}"
    return detail


def _still_served(client: TestClient, execution_id: int) -> None:
    """The same client (connection, session) still works after the bad request."""
    response = client.get(f"/api/executions/{execution_id}")
    assert response.status_code == 200 and response.json()["id"] == execution_id


def test_ids_beyond_sqlite_integers(sample: tuple[TestClient, list[int]]) -> None:
    client, (done, active, _) = sample
    limit = f"less than or equal to {DB_MAX}"
    cases: list[tuple[str, str, Any, tuple[str, ...]]] = [
        ("GET", f"/api/executions/{BIG}", None, ("execution_id", limit)),
        ("GET", f"/api/executions/{-BIG}", None, ("execution_id", "greater than or equal to 1")),
        ("GET", f"/api/executions/{BIG}/current", None, ("execution_id", limit)),
        ("GET", f"/api/executions/{BIG}/events", None, ("execution_id", limit)),
        ("POST", f"/api/executions/{BIG}/skip", None, ("execution_id", limit)),
        ("GET", f"/api/executions/{done}/steps/{BIG}/candidates/{SEGMENTS[0]}/replay", None, ("step", limit)),
        ("GET", f"/api/executions/{done}/steps/{-BIG}/candidates/{SEGMENTS[0]}/replay", None, ("step",)),
        ("GET", f"/api/executions/{BIG}/steps/0/candidates/{SEGMENTS[0]}/replay", None, ("execution_id", limit)),
        ("GET", f"/api/jobs/{BIG}", None, ("job_id", limit)),
        ("POST", f"/api/jobs/{BIG}/cancel", None, ("job_id", limit)),
        ("GET", f"/api/evaluations/{BIG}", None, ("run_id", limit)),
        ("GET", f"/api/evaluations?model_id={BIG}", None, ("model_id", limit)),
        ("GET", f"/api/models/{BIG}", None, ("model_id", limit)),
        ("GET", f"/api/viewer?execution={BIG}", None, ("execution", limit)),
        ("POST", "/api/viewer/bind", {"execution_id": BIG, "view_key": "tab1"}, ("execution_id", limit)),
        ("POST", "/api/viewer/play", {"execution_id": BIG, "step": 0, "segment": SEGMENTS[0]}, ("execution_id",)),
        ("POST", "/api/viewer/play", {"execution_id": done, "step": BIG, "segment": SEGMENTS[0]}, ("step", limit)),
        ("POST", "/api/jobs", {"kind": "test_sum", "params": {"numbers": [1]}, "after_job_id": BIG},
         ("after_job_id", limit)),
        ("POST", f"/api/executions/{active}/commit", {"step": 2, "segment": SEGMENTS[2], "candidate_id": BIG},
         ("candidate_id", limit)),
        ("POST", f"/api/executions/{BIG}/steps/0/review", {"verdict": "accepted"}, ("execution_id", limit)),
        ("POST", f"/api/executions/{done}/steps/{BIG}/review", {"verdict": "accepted"}, ("step", limit)),
        ("GET", f"/api/executions/{BIG}/steps/0/review", None, ("execution_id", limit)),
        ("GET", f"/api/executions/{done}/steps/{-BIG}/review", None, ("step",)),
    ]
    for method, url, body, words in cases:
        _assert_clear_4xx(_request(client, method, url, body), *words)
        _still_served(client, done)
    with client.app.state.session_factory() as session:  # nothing was changed on the way
        assert session.query(Step).filter(Step.execution_id == active).count() == 3
        assert session.query(StepReview).count() == 0


def test_paging_beyond_sqlite_integers(sample: tuple[TestClient, list[int]]) -> None:
    client, (done, _, _) = sample
    for url, words in [
        ("/api/executions?offset=1e30", ("offset", "valid integer")),
        (f"/api/executions?offset={BIG}", ("offset", f"less than or equal to {DB_MAX}")),
        (f"/api/executions?limit={BIG}", ("limit", "less than or equal to 500")),
        ("/api/executions?limit=1e30", ("limit",)),
        (f"/api/jobs?offset={BIG}", ("offset",)),
        (f"/api/models?offset={BIG}", ("offset",)),
        (f"/api/evaluations?offset={BIG}", ("offset",)),
        (f"/api/labelers?offset={BIG}", ("offset",)),
        (f"/api/reviews?offset={BIG}", ("offset",)),
        (f"/api/reviews?limit={BIG}", ("limit",)),
        (f"/api/executions?offset={-BIG}", ("offset", "greater than or equal to 0")),
    ]:
        _assert_clear_4xx(client.get(url), *words)
        _still_served(client, done)
    # The largest offset SQLite takes is still a valid (empty) page.
    page = client.get(f"/api/executions?offset={DB_MAX}")
    assert page.status_code == 200 and page.json()["items"] == [] and page.json()["total"] == 3


def test_non_finite_numbers_in_json_bodies(sample: tuple[TestClient, list[int]]) -> None:
    client, (done, _, _) = sample
    for method, url, body, field, sent in [
        ("POST", "/api/labelers", '{"name": NaN}', "name", "NaN"),
        ("POST", "/api/labelers", '{"name": {"nested": [NaN, -Infinity]}}', "name", {"nested": ["NaN", "-Infinity"]}),
        ("POST", "/api/viewer/control", '{"action": "seek", "frame": Infinity}', "frame", "Infinity"),
        ("POST", "/api/viewer/bind", '{"execution_id": -Infinity, "view_key": "tab1"}', "execution_id", "-Infinity"),
        ("POST", "/api/executions", '{"task": "overhand", "seed": NaN}', "seed", "NaN"),
    ]:
        response = _request(client, method, url, body)
        detail = _assert_clear_4xx(response, field)
        assert response.status_code == 422 and detail.startswith("invalid request: body."), detail
        errors = response.json()["errors"]  # the usual shape, the value as sent
        assert [e["input"] for e in errors if e["loc"][-1] == field] == [sent], errors
        _still_served(client, done)
    # Malformed JSON stays a 400.
    _assert_clear_4xx(_request(client, "POST", "/api/labelers", '{"name": '), "malformed JSON body")


def test_export_labels_of_an_unknown_task(sample: tuple[TestClient, list[int]]) -> None:
    client, (done, _, _) = sample
    response = client.get("/api/exports/labels.h5", params={"task": "granny"})
    assert response.status_code == 422
    _assert_clear_4xx(response, "unknown task 'granny'", "figure_eight", "overhand")
    _still_served(client, done)
    assert client.get("/api/exports/labels.h5", params={"task": "overhand"}).status_code == 200


def test_play_with_no_viewer_to_play_in(sample: tuple[TestClient, list[int]]) -> None:
    client, (done, _, _) = sample
    t = 4
    with client.app.state.session_factory() as session:  # a replay for step 0's top candidate
        step_id = session.query(Step.id).filter(Step.execution_id == done, Step.index == 0).scalar()
        session.execute(update(Candidate).where(Candidate.step_id == step_id, Candidate.segment_name == SEGMENTS[0])
                        .values(sim_status=CandidateStatus.DONE, replay_rope=np.zeros((t, 50, 3), np.float32),
                                replay_grippers=np.repeat(np.eye(4, dtype=np.float32)[None, None], t, 0).repeat(2, 1),
                                replay_opening=np.zeros((t, 2), np.float32),
                                replay_time=np.linspace(0, 0.3, t).astype(np.float32)))
        session.commit()
    assert client.get(f"/api/executions/{done}/steps/0/candidates/{SEGMENTS[0]}/replay").status_code == 200
    play = {"execution_id": done, "step": 0, "segment": SEGMENTS[0]}
    response = client.post("/api/viewer/play", json=play)
    assert response.status_code == 404
    _assert_clear_4xx(response, "no viser client", f"execution {done}")
    _assert_clear_4xx(client.post("/api/viewer/play", json={**play, "view_key": "tab9"}), "view tab9")
    _assert_clear_4xx(client.post("/api/viewer/play", json={**play, "client_id": 999}), "client 999")
    _still_served(client, done)


@pytest.fixture
def served(db_url: str) -> Iterator[int]:
    """The app served by uvicorn on a free local port (the TestClient cannot see a dropped connection)."""
    import uvicorn

    settings = Settings(database_url=db_url, **{**FAST_JOBS, "viser_enabled": False}, library_paths=(),
                        prepare_ahead=False, auto_simulate=0, sim_workers=1, start_worker=False)
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield server.servers[0].sockets[0].getsockname()[1]
    server.should_exit = True
    thread.join(timeout=30)


def test_bad_requests_keep_the_connection(served: int) -> None:
    connection = http.client.HTTPConnection("127.0.0.1", served, timeout=30)
    try:
        for method, url, body in [
            ("GET", f"/api/executions/{BIG}", None),
            ("GET", f"/api/jobs?offset={BIG}", None),
            ("POST", "/api/labelers", '{"name": NaN}'),
            ("GET", "/api/exports/labels.h5?task=granny", None),
        ]:
            connection.request(method, url, body=body, headers={"Content-Type": "application/json"} if body else {})
            response = connection.getresponse()
            text = response.read().decode()
            assert 400 <= response.status < 500, f"{method} {url}: {response.status} {text[:300]}"
            connection.request("GET", "/api/health")  # on the same (kept-alive) connection
            health = connection.getresponse()
            assert health.status == 200 and b'"ok"' in health.read(), f"after {method} {url}"
    finally:
        connection.close()


@pytest.mark.parametrize(("body", "where"), [
    ('{"kind": "test_sum", "params": {"numbers": [1.0, NaN]}}', "params.numbers[1]"),
    ('{"kind": "test_sum", "params": {"numbers": [1.0], "step_seconds": Infinity}}', "params.step_seconds"),
    ('{"kind": "test_sum", "params": {"numbers": [1.0], "extra": {"deep": [{"x": -Infinity}]}}}',
     "params.extra.deep[0].x"),
])
def test_non_finite_numbers_in_job_params(sample: tuple[TestClient, list[int]], body: str, where: str) -> None:
    """JSON's NaN / Infinity inside a job's params would be stored as null: a 422 naming where it is."""
    client, (done, _, _) = sample
    response = _request(client, "POST", "/api/jobs", body)
    assert response.status_code == 422, response.text
    _assert_clear_4xx(response, where, "not a finite number")
    assert client.get("/api/jobs").json()["total"] == 0  # nothing queued
    _still_served(client, done)
    ok = _request(client, "POST", "/api/jobs", '{"kind": "test_sum", "params": {"numbers": [1.0, 2.5]}}')
    assert ok.status_code == 201, ok.text
