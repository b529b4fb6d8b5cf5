"""Registering and listing labelers, with label counts."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlalchemy import func, select

from db.models import Labeler
from tests.db.sample_data import populate


def _n_labelers(client: TestClient) -> int:
    with client.app.state.session_factory() as session:
        return session.scalar(select(func.count()).select_from(Labeler))


def test_register_and_list(client: TestClient) -> None:
    with client.app.state.session_factory() as session:
        populate(session)  # alice (3 committed steps), bob (2 + 4)
    created = client.post("/api/labelers", json={"name": "carol.d-2", "display_name": "Carol D"})
    assert created.status_code == 201
    assert created.json()["name"] == "carol.d-2" and created.json()["n_committed_steps"] == 0
    page = client.get("/api/labelers").json()
    assert page["total"] == 3
    counts = {item["name"]: (item["n_committed_steps"], item["n_executions"]) for item in page["items"]}
    assert counts == {"alice": (3, 1), "bob": (6, 2), "carol.d-2": (0, 0)}
    assert client.get("/api/labelers/bob").json()["n_committed_steps"] == 6
    missing = client.get("/api/labelers/nobody")
    assert missing.status_code == 404 and missing.json()["detail"] == "labeler 'nobody' not found"
    assert [i["name"] for i in client.get("/api/labelers", params={"limit": 1, "offset": 1}).json()["items"]] == ["bob"]


def test_bad_labelers_are_refused_and_nothing_is_stored(client: TestClient) -> None:
    assert client.post("/api/labelers", json={"name": "alice"}).status_code == 201
    duplicate = client.post("/api/labelers", json={"name": "alice"})
    assert duplicate.status_code == 409 and duplicate.json()["detail"] == "labeler 'alice' already exists"
    for body in (
        {"name": ""},
        {"name": "has space"},
        {"name": "x" * 65},
        {"name": "-dash"},
        {},
        {"name": "ok", "admin": True},
        {"name": "ok", "display_name": "y" * 129},
        ["alice"],
    ):
        response = client.post("/api/labelers", json=body)
        assert response.status_code == 422, body
        assert response.json()["detail"].startswith("invalid request: body"), response.json()
    malformed = client.post("/api/labelers", content=b"name=alice", headers={"Content-Type": "application/json"})
    assert malformed.status_code == 400 and "malformed JSON body" in malformed.json()["detail"]
    assert _n_labelers(client) == 1
