"""The pull test in the labeling app (issue 21): a simulated candidate carries the pull test's verdict
and a replay of the pull; the API and commits judge by the verdict; a row simulated before the pull
test (no verdict) is judged by its loose knot, marked as such."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select, update

from core.sim.pull import PullVerdict
from core.sim.state import RopeState
from db.models import Candidate, CandidateStatus, Execution, Step
from db.session import create_session_factory
from server.labeling.task_info import task_info
from server.labeling.views import candidate_public, judgement
from tests.server.conftest import ClientFactory, labeling_settings, wait_for_candidates
from tests.tiny_library import SEGMENTS

ALICE = {"X-Knotlab-Labeler": "alice"}
THREAD = SEGMENTS[2]  # ties the overhand from its own start state, and it survives the pull
START = {"task": "overhand", "seed": 3, "initial_state_from": "library_start", "start_segment": THREAD}
PASSED = PullVerdict(goal="overhand", knot_over="overhand", knot_under="overhand", pulled_distance=0.2, distance=0.2,
                     slipped=False, flips=0, max_penetration=0.001, failure=None, n_crossings=3)


def _candidate(**values: Any) -> Candidate:
    base: dict[str, Any] = {"id": 1, "step_id": 1, "rank": 0, "segment_name": "s", "registration_cost": 0.1,
                            "sim_status": CandidateStatus.DONE, "knot_type": "overhand", "failure_cause": None}
    return Candidate(**{**base, **values})


def test_judgement_of_candidates() -> None:
    fell_apart = dataclasses.replace(PASSED, knot_under="unknot").to_dict()
    slipped = dataclasses.replace(PASSED, slipped=True, pulled_distance=0.14).to_dict()
    assert judgement(_candidate(sim_status=CandidateStatus.PENDING), "overhand") == (None, None)
    assert judgement(_candidate(failure_cause="misgrasp"), "overhand") == (False, None)
    assert judgement(_candidate(knot_type="unknot"), "overhand") == (False, None)
    assert judgement(_candidate(pull_verdict=PASSED.to_dict()), "overhand") == (True, "pull")
    assert judgement(_candidate(pull_verdict=fell_apart), "overhand") == (False, "pull")
    assert judgement(_candidate(pull_verdict=slipped), "overhand") == (False, "pull")
    assert judgement(_candidate(knot_type="figure_eight", pull_verdict=PASSED.to_dict()), "figure_eight") == (
        False, "pull")  # a verdict on another goal confirms nothing
    assert judgement(_candidate(pull_verdict=None), "overhand") == (True, "loose")  # simulated before the pull test

    shown = candidate_public(_candidate(pull_verdict=slipped), "overhand")
    assert shown["reaches_goal"] is False and shown["judged_by"] == "pull"
    assert shown["pull"] == {"goal": "overhand", "passed": False, "reason": "slipped after 14 of 20 cm",
                             "knot_over": "overhand", "knot_under": "overhand", "pulled_distance_m": 0.14,
                             "distance_m": 0.2, "slipped": True, "flips": 0, "failure": None}
    assert candidate_public(_candidate(sim_status=CandidateStatus.RUNNING), "overhand")["pull"] is None


@pytest.fixture
def lab(make_client: ClientFactory, tiny_library: Path) -> TestClient:
    client = make_client(**labeling_settings(tiny_library, viser_enabled=False, prepare_ahead=False))
    assert client.post("/api/labelers", json={"name": "alice"}).status_code == 201
    return client


def _shown(client: TestClient, eid: int, segment: str) -> dict[str, Any]:
    current = client.get(f"/api/executions/{eid}/current").json()
    return next(c for c in current["candidates"] if c["segment"] == segment)


def test_a_simulated_candidate_carries_the_pull_verdict(lab: TestClient, db_url: str) -> None:
    created = lab.post("/api/executions", json=START, headers=ALICE)
    assert created.status_code == 201, created.text
    eid = created.json()["id"]
    assert lab.post(f"/api/executions/{eid}/steps/0/simulate", json={"segments": [THREAD]},
                    headers=ALICE).json()["queued"] == [THREAD]
    wait_for_candidates(lab, eid, {THREAD})

    shown = _shown(lab, eid, THREAD)
    assert shown["status"] == "done" and shown["knot_type"] == "overhand" and shown["failure_cause"] is None
    assert shown["reaches_goal"] is True and shown["judged_by"] == "pull"
    pull = shown["pull"]
    assert pull["passed"] is True and pull["reason"] is None and pull["goal"] == "overhand"
    assert pull["knot_over"] == pull["knot_under"] == "overhand"
    assert pull["slipped"] is False and pull["pulled_distance_m"] == pytest.approx(0.2) and pull["distance_m"] == 0.2

    factory = create_session_factory(create_engine(db_url))
    with factory() as session:
        row = session.scalars(select(Candidate).join(Step).where(Step.execution_id == eid,
                                                                 Candidate.segment_name == THREAD)).one()
        assert PullVerdict.from_dict(row.pull_verdict).to_dict() == row.pull_verdict  # stored whole
        assert row.pull_verdict["passed"] is True
        outcome_nodes = RopeState.from_array(row.outcome_state, link_length=task_info("overhand").rope.link_length
                                             ).nodes()
        pull_from = row.pull_replay_from
        assert pull_from is not None and row.replay_rope.shape[0] > pull_from

    # The replay: the action, then the pull from the settled outcome, its ends pulled apart.
    replay = lab.get(f"/api/executions/{eid}/steps/0/candidates/{THREAD}/replay").json()
    n = replay["n_frames"]
    assert replay["pull_from"] == pull_from and 2 <= pull_from <= 60 and 2 <= n - pull_from <= 30
    assert np.all(np.diff(replay["time"]) > 0)
    rope = np.asarray(replay["rope"])
    assert rope.shape == (n, 71, 3) and np.abs(rope[pull_from] - outcome_nodes).max() < 1e-4
    gap = [float(np.linalg.norm(rope[t, 0] - rope[t, -1])) for t in (pull_from, n - 1)]
    assert gap[1] > gap[0] + 0.1, gap
    grippers = np.asarray(replay["gripper_hmats"])
    assert np.linalg.norm(grippers[-1, 0, :3, 3] - grippers[-1, 1, :3, 3]) > np.linalg.norm(
        grippers[pull_from, 0, :3, 3] - grippers[pull_from, 1, :3, 3]) + 0.15

    # As if the pull had found the knot falling apart: not a tie, committing it does not complete.
    fell_apart = dataclasses.replace(PullVerdict.from_dict(row.pull_verdict), knot_under="unknot").to_dict()
    with factory() as session:
        session.execute(update(Candidate).where(Candidate.id == row.id).values(pull_verdict=fell_apart))
        session.commit()
    shown = _shown(lab, eid, THREAD)
    assert shown["knot_type"] == "overhand" and shown["reaches_goal"] is False and shown["judged_by"] == "pull"
    assert shown["pull"]["passed"] is False and shown["pull"]["knot_under"] == "unknot"
    assert shown["pull"]["reason"] == "pulled: overhand (closed over), unknot (closed under)"
    committed = lab.post(f"/api/executions/{eid}/commit", json={"step": 0, "segment": THREAD}, headers=ALICE)
    assert committed.status_code == 200, committed.text
    assert committed.json()["status"] == "in_progress" and committed.json()["step"] == 1
    with factory() as session:
        step0 = session.scalars(select(Step).where(Step.execution_id == eid, Step.index == 0)).one()
        assert step0.action == THREAD and step0.result_is_knot is False
    assert lab.post(f"/api/executions/{eid}/undo", headers=ALICE).json()["step"] == 0

    # A row simulated before the pull test (no verdict): its loose knot counts, marked as loose.
    with factory() as session:
        session.execute(update(Candidate).where(Candidate.id == row.id).values(pull_verdict=None))
        session.commit()
    shown = _shown(lab, eid, THREAD)
    assert shown["reaches_goal"] is True and shown["judged_by"] == "loose" and shown["pull"] is None
    done = lab.post(f"/api/executions/{eid}/commit", json={"step": 0, "segment": THREAD}, headers=ALICE).json()
    assert done["status"] == "complete" and done["execution"]["knot_type"] == "overhand"
    with factory() as session:
        assert session.get_one(Execution, eid).status == "complete"
