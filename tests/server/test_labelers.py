"""Registering and listing labelers, with label counts and throughput."""

from __future__ import annotations

import datetime as dt
from typing import cast

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from db.models import ExecutionStatus, Labeler, Library
from tests.db.sample_data import SEGMENTS, add_execution, populate


def _session(client: TestClient) -> Session:
    """A session on the app's database (TestClient types its app as any ASGI callable)."""
    return cast(FastAPI, client.app).state.session_factory()


def _n_labelers(client: TestClient) -> int:
    with _session(client) as session:
        return session.scalar(select(func.count()).select_from(Labeler)) or 0


def test_register_and_list(client: TestClient) -> None:
    with _session(client) as session:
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


def test_throughput_from_commit_gaps_with_breaks_left_out(client: TestClient) -> None:
    """alice commits at 0, 30 and 90 s, and after a two-hour break at 7290 and 7330 s (another
    execution): three measured labels (30, 60, 40 s); bob commits once (nothing to measure); carol never."""
    start = dt.datetime(2026, 3, 1, 9, 0, tzinfo=dt.UTC)
    rng = np.random.default_rng(0)
    with _session(client) as session:
        alice, bob = Labeler(name="alice"), Labeler(name="bob")
        library = Library(name="overhand-t", task="overhand", path="unused.h5", sha256="0" * 64,
                          n_segments=len(SEGMENTS), segment_names=SEGMENTS)
        runs = [(alice, [0, 30, 90]), (alice, [7290, 7330]), (bob, [50])]
        for labeler, offsets in runs:
            execution = add_execution(session, rng, task="overhand", labeler=labeler, library=library,
                                      n_steps=len(offsets), status=ExecutionStatus.IN_PROGRESS, seed=1)
            for step, offset in zip(execution.steps, offsets, strict=True):
                step.committed_at = start + dt.timedelta(seconds=offset)
        session.commit()
    assert client.post("/api/labelers", json={"name": "carol"}).status_code == 201
    items = {i["name"]: i for i in client.get("/api/labelers").json()["items"]}
    assert items["alice"]["median_seconds_per_label"] == pytest.approx(40.0)
    assert items["alice"]["labels_per_hour"] == pytest.approx(3 * 3600 / 130)
    for name in ("bob", "carol"):
        assert items[name]["labels_per_hour"] is None and items[name]["median_seconds_per_label"] is None
    assert client.get("/api/labelers/alice").json()["labels_per_hour"] == pytest.approx(3 * 3600 / 130)
    me = client.get("/api/labelers/me", headers={"X-Knotlab-Labeler": "alice"}).json()
    assert me["median_seconds_per_label"] == pytest.approx(40.0)
