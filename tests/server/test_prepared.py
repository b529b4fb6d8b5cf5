"""Steps prepared in idle worker time (server.labeling.prepared): background jobs wait for
candidates and run one at a time; a prepared start, taken in whatever state its simulations are,
gives exactly the outcomes of the same seed started afresh; committing the likely candidate finds
the next step simulated, with the outcomes the simulator gives."""

from __future__ import annotations

import concurrent.futures as cf
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from core.benchmark.mdp import Transition
from core.demos.library import read_library
from core.sim.state import RopeState
from db.models import Candidate, Step
from db.session import create_db_engine, create_session_factory
from server.labeling.prepared import Preparer, start_key, step_key
from server.labeling.simulator import SimulationService
from server.labeling.task_info import task_info
from tests.server.conftest import ClientFactory, labeling_settings, wait_for_candidates
from tests.tiny_library import SEGMENTS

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
        for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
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
        starts = [p for p in client.get("/api/executions/prepared").json() if p["kind"] == "start"]
        if starts and starts[0]["state_ready"] and starts[0]["candidates_ready"] >= ready:
            return starts[0]
        assert time.monotonic() < deadline, starts
        time.sleep(0.1)


def _outcomes(db_url: str, execution_id: int, step: int = 0) -> dict[str, np.ndarray]:
    session_factory = create_session_factory(create_db_engine(db_url))
    with session_factory() as session:
        rows = session.execute(select(Candidate.segment_name, Candidate.outcome_state).join(Step)
                               .where(Step.execution_id == execution_id, Step.index == step,
                                      Candidate.outcome_state.is_not(None)))
        return {name: np.asarray(state) for name, state in rows}


def _skip(client: TestClient, execution: dict[str, Any]) -> None:
    assert client.post(f"/api/executions/{execution['id']}/skip", headers=ALICE).status_code == 200


@pytest.mark.slow  # ~2.5 min: two executions simulated to the same outcomes
def test_a_prepared_start_has_the_outcomes_of_the_same_seed_started_afresh(
    make_client: ClientFactory, tiny_library: Path, db_url: str
) -> None:
    client = make_client(**labeling_settings(tiny_library, viser_enabled=False, auto_simulate=2, sim_workers=1))
    assert client.post("/api/labelers", json={"name": "alice"}).status_code == 201
    first = client.post("/api/executions", json=RANDOM_START, headers=ALICE).json()
    top = {c["segment"] for c in client.get(f"/api/executions/{first['id']}/current").json()["candidates"][:2]}
    wait_for_candidates(client, first["id"], top)
    _skip(client, first)  # else its likely next step would be prepared too, before the next start

    # Taken at once: its simulations may be finished, running (adopted) or not started (queued anew).
    early = client.post("/api/executions", json=RANDOM_START, headers=ALICE).json()
    wait_for_candidates(client, early["id"], top)
    _skip(client, early)
    # Taken when ready: every candidate is there when the execution starts.
    prepared = _prepared(client, ready=2)
    assert prepared["candidates_total"] == 2
    ready = client.post("/api/executions", json=RANDOM_START, headers=ALICE).json()
    assert ready["seed"] == prepared["seed"]
    current = client.get(f"/api/executions/{ready['id']}/current").json()
    assert [c["status"] for c in current["candidates"][:2]] == ["done", "done"]
    _skip(client, ready)

    for taken in (early, ready):
        fresh = client.post("/api/executions", json={**RANDOM_START, "seed": taken["seed"]}, headers=ALICE).json()
        wait_for_candidates(client, fresh["id"], top)
        expected, got = _outcomes(db_url, fresh["id"]), _outcomes(db_url, taken["id"])
        assert set(got) == set(expected) == top
        for name in top:
            np.testing.assert_array_equal(got[name], expected[name])


@pytest.mark.slow  # ~45 s of candidate simulation
def test_committing_the_likely_candidate_finds_the_next_step_simulated(
    make_client: ClientFactory, tiny_library: Path, db_url: str
) -> None:
    client = make_client(**labeling_settings(tiny_library, viser_enabled=False, auto_simulate=2, sim_workers=1))
    assert client.post("/api/labelers", json={"name": "alice"}).status_code == 201
    start = {**RANDOM_START, "seed": 3, "start_segment": SEGMENTS[0]}  # a seeded start: not prepared
    eid = client.post("/api/executions", json=start, headers=ALICE).json()["id"]
    top = {c["segment"] for c in client.get(f"/api/executions/{eid}/current").json()["candidates"][:2]}
    current = wait_for_candidates(client, eid, top)
    # Without a model the likely commit is the best-ranked candidate that neither fails nor ties the knot.
    likely = next(c["segment"] for c in current["candidates"] if c["status"] == "done"
                  and c["failure_cause"] is None and not c["reaches_goal"])
    deadline = time.monotonic() + 120
    while not any(p["execution_id"] == eid and p["candidates_ready"] == 2
                  for p in client.get("/api/executions/prepared").json()):
        assert time.monotonic() < deadline, client.get("/api/executions/prepared").json()
        time.sleep(0.1)

    committed = client.post(f"/api/executions/{eid}/commit", json={"step": 0, "segment": likely}, headers=ALICE)
    assert committed.status_code == 200, committed.text
    step1 = client.get(f"/api/executions/{eid}/current").json()
    assert step1["step"] == 1 and [c["status"] for c in step1["candidates"][:2]] == ["done", "done"]

    library = read_library(tiny_library)
    mdp = task_info("overhand").mdp
    session_factory = create_session_factory(create_db_engine(db_url))
    with session_factory() as session:
        state = np.asarray(session.scalar(select(Step.state).where(Step.execution_id == eid, Step.index == 1)))
    outcomes = _outcomes(db_url, eid, step=1)
    assert len(outcomes) == 2
    with Transition(mdp) as transition:
        for name, outcome_state in outcomes.items():
            expected = transition(RopeState.from_array(state, link_length=mdp.rope.link_length), library[name])
            np.testing.assert_array_equal(outcome_state, expected.next_state.to_array())


def test_next_steps_are_kept_for_the_most_recently_prepared_executions_only(db_url: str) -> None:
    simulator = SimulationService(create_session_factory(create_db_engine(db_url)), workers=1, max_frames=10)
    preparer = Preparer(simulator, count=1, max_frames=10, max_executions=2)
    info = task_info("overhand")
    for execution_id in (1, 2, 3):  # steps without candidates: nothing to simulate
        preparer.prepare(step_key(execution_id), None, info, lambda: (np.zeros((70, 13)), np.zeros((0, 3)), []),  # type: ignore[arg-type]
                         source=f"outcome {execution_id}")
    preparer.prepare(start_key("overhand", "perturbed", 1), None, info,  # type: ignore[arg-type]
                     lambda: (np.zeros((70, 13)), np.zeros((0, 3)), []), seed=7)
    deadline = time.monotonic() + 10
    while not all(p["state_ready"] for p in preparer.summaries()):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert sorted(p.get("execution_id") or 0 for p in preparer.summaries()) == [0, 2, 3]
    assert preparer.take(step_key(3), source="another outcome") is None  # a different commit: not this step
    assert preparer.take(step_key(3), source="outcome 3") is not None
    assert preparer.take(start_key("overhand", "perturbed", 1)).seed == 7  # type: ignore[union-attr]
    assert [p["execution_id"] for p in preparer.summaries()] == [2]
