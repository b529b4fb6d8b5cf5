"""The agreement summary (GET /api/agreement) on rows as labelling leaves them: executions of several
labellers from the same start states, first steps committed to the same or other candidates."""

from __future__ import annotations

from typing import cast

import numpy as np
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import Execution, ExecutionStatus, Labeler, Library
from tests.db.sample_data import SEGMENTS, add_execution, rope_state


def _session(client: TestClient) -> Session:
    """A session on the app's database (TestClient types its app as any ASGI callable)."""
    return cast(FastAPI, client.app).state.session_factory()


def _labelled(session: Session, rng: np.random.Generator, library: Library, labeler: Labeler, *, task: str,
              start: np.ndarray, rank: int | None) -> None:
    """An execution of ``labeler`` from ``start`` whose step 0 committed the candidate of ``rank``
    (None: step 0 not committed)."""
    execution = add_execution(session, rng, task=task, labeler=labeler, library=library, n_steps=2,
                              status=ExecutionStatus.IN_PROGRESS, seed=1, committed=0 if rank is None else 1)
    execution.initial_state = start.copy()
    if rank is not None:
        execution.steps[0].action = execution.steps[0].candidates[rank].segment_name


def test_agreement_per_task_and_labeller_pair(client: TestClient) -> None:
    rng = np.random.default_rng(3)
    s1, s2, s3, s4 = (rope_state(rng) for _ in range(4))
    with _session(client) as session:
        alice, bob, carol = (Labeler(name=n) for n in ("alice", "bob", "carol"))
        library = Library(name="overhand-a", task="overhand", path="unused.h5", sha256="0" * 64,
                          n_segments=len(SEGMENTS), segment_names=SEGMENTS)
        # rank 0 and 1 end with 3 crossings and no knot (sample_data), rank 2 was never simulated
        for labeler, start, rank in [(alice, s1, 0), (bob, s1, 0), (carol, s1, 1),  # carol: same outcome
                                     (alice, s1, 2),  # alice's second run from s1: her first counts
                                     (alice, s2, 0), (bob, s2, 2), (carol, s2, None),  # carol's not committed
                                     (alice, s3, 0)]:  # alice alone
            _labelled(session, rng, library, labeler, task="overhand", start=start, rank=rank)
        for labeler in (alice, bob, carol):
            _labelled(session, rng, library, labeler, task="figure_eight", start=s4, rank=1)
        carols = session.scalars(select(Execution).where(Execution.labeler == carol, Execution.task == "figure_eight"))
        step = carols.one().steps[0]
        step.candidates = [c for c in step.candidates if c.segment_name != step.action]  # stored without it
        session.commit()

    summary = client.get("/api/agreement")
    assert summary.status_code == 200, summary.text
    by_task = {row["task"]: row for row in summary.json()}
    assert list(by_task) == ["figure_eight", "overhand"]
    overhand = by_task["overhand"]
    assert (overhand["n_shared_states"], overhand["n_comparisons"]) == (2, 4)
    assert (overhand["n_same_action"], overhand["n_same_outcome"]) == (1, 3)
    assert overhand["same_action_rate"] == 0.25 and overhand["same_outcome_rate"] == 0.75
    pairs = {(p["labeler_a"], p["labeler_b"]): (p["n_shared_states"], p["same_action_rate"], p["same_outcome_rate"])
             for p in overhand["pairs"]}
    assert pairs == {("alice", "bob"): (2, 0.5, 0.5), ("alice", "carol"): (1, 0.0, 1.0),
                     ("bob", "carol"): (1, 0.0, 1.0)}
    eight = by_task["figure_eight"]  # carol's committed candidate is not stored: her outcome is unknown
    assert (eight["n_shared_states"], eight["n_comparisons"], eight["n_outcomes_compared"]) == (1, 3, 1)
    assert (eight["same_action_rate"], eight["same_outcome_rate"]) == (1.0, 1.0)
    carol_pairs = [p for p in eight["pairs"] if p["labeler_b"] == "carol"]
    assert [(p["n_same_action"], p["n_outcomes_compared"], p["same_outcome_rate"]) for p in carol_pairs] == \
        [(1, 0, None), (1, 0, None)]
    only = client.get("/api/agreement", params={"task": "overhand"}).json()
    assert [row["task"] for row in only] == ["overhand"] and only[0] == overhand


def test_no_shared_state_and_bad_queries(client: TestClient) -> None:
    assert client.get("/api/agreement").json() == []
    assert client.get("/api/agreement", params={"task": "overhand"}).json() == []
    unknown = client.get("/api/agreement", params={"task": "granny"})
    assert unknown.status_code == 404 and "unknown task 'granny'" in unknown.json()["detail"]
    for task in ("", "x" * 65):
        bad = client.get("/api/agreement", params={"task": task})
        assert bad.status_code == 422 and bad.json()["detail"].startswith("invalid request: query.task")
