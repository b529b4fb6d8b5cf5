"""The next random start, prepared in idle worker time (server.labeling.prepared_starts): background
jobs wait for candidates and run one at a time, and a prepared start, taken in whatever state its
simulations are, gives exactly the outcomes of the same seed started afresh."""

from __future__ import annotations

import concurrent.futures as cf
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from db.models import Candidate, Step
from db.session import create_db_engine, create_session_factory
from server.labeling.simulator import SimulationService
from tests.server.conftest import ClientFactory, labeling_settings, wait_for_candidates

ALICE = {"X-Knotlab-Labeler": "alice"}
RANDOM_START = {"task": "overhand", "initial_state_from": "library_start"}


def timed_sleep(seconds: float) -> tuple[float, float]:
    """Runs in a worker process: when it started and ended (wall clock, shared by the processes)."""
    start = time.time()
    time.sleep(seconds)
    return start, time.time()


def test_background_jobs_run_one_at_a_time_and_can_be_cancelled_until_they_start(db_url: str) -> None:
    simulator = SimulationService(create_session_factory(create_db_engine(db_url)), workers=2, max_frames=10)
    simulator.start()
    try:
        futures = [simulator.run_in_background(timed_sleep, 0.3) for _ in range(3)]
        queued = simulator.run_in_background(timed_sleep, 0.3)
        assert queued.cancel()  # the first job has not finished: this one is still queued
        spans = sorted(f.result(timeout=60) for f in futures)
        for (_, end), (start, _) in zip(spans, spans[1:]):
            assert start >= end - 0.01  # never two at once, though two workers are idle
        assert queued.cancelled()
        waiting = simulator.run_in_background(timed_sleep, 5.0)
        behind = simulator.run_in_background(timed_sleep, 0.1)
    finally:
        simulator.stop()
    with pytest.raises((RuntimeError, cf.CancelledError)):
        waiting.result(timeout=10)  # a stop fails what ran and cancels what waited
    assert behind.cancelled()


def _prepared(client: TestClient, *, ready: int, timeout: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        starts = client.get("/api/executions/prepared-starts").json()
        if starts and starts[0]["state_ready"] and starts[0]["candidates_ready"] >= ready:
            return starts[0]
        assert time.monotonic() < deadline, starts
        time.sleep(0.1)


def _outcomes(db_url: str, execution_id: int) -> dict[str, np.ndarray]:
    session_factory = create_session_factory(create_db_engine(db_url))
    with session_factory() as session:
        rows = session.execute(select(Candidate.segment_name, Candidate.outcome_state).join(Step)
                               .where(Step.execution_id == execution_id, Candidate.outcome_state.is_not(None)))
        return {name: np.asarray(state) for name, state in rows}


def test_a_prepared_start_has_the_outcomes_of_the_same_seed_started_afresh(
    make_client: ClientFactory, tiny_library: Path, db_url: str
) -> None:
    client = make_client(**labeling_settings(tiny_library, viser_enabled=False, auto_simulate=2, sim_workers=1))
    assert client.post("/api/labelers", json={"name": "alice"}).status_code == 201
    first = client.post("/api/executions", json=RANDOM_START, headers=ALICE).json()
    top = {c["segment"] for c in client.get(f"/api/executions/{first['id']}/current").json()["candidates"][:2]}
    wait_for_candidates(client, first["id"], top)

    # Taken at once: its simulations may be finished, running (adopted) or not started (queued anew).
    early = client.post("/api/executions", json=RANDOM_START, headers=ALICE).json()
    wait_for_candidates(client, early["id"], top)
    # Taken when ready: every candidate is there when the execution starts.
    prepared = _prepared(client, ready=2)
    assert prepared["candidates_total"] == 2
    ready = client.post("/api/executions", json=RANDOM_START, headers=ALICE).json()
    assert ready["seed"] == prepared["seed"]
    current = client.get(f"/api/executions/{ready['id']}/current").json()
    assert [c["status"] for c in current["candidates"][:2]] == ["done", "done"]

    for taken in (early, ready):
        fresh = client.post("/api/executions", json={**RANDOM_START, "seed": taken["seed"]}, headers=ALICE).json()
        wait_for_candidates(client, fresh["id"], top)
        expected, got = _outcomes(db_url, fresh["id"]), _outcomes(db_url, taken["id"])
        assert set(got) == set(expected) == top
        for name in top:
            np.testing.assert_array_equal(got[name], expected[name])
