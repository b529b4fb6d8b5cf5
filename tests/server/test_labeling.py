"""The labeling session through the API, on the real simulator and the four-segment test library:
a full execution to the knot, bad input, concurrent labelers and two tabs."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from db.models import Candidate, Execution, Step
from db.session import create_session_factory
from tests.server.conftest import ClientFactory, labeling_settings, wait_for_candidates
from tests.tiny_library import SEGMENTS

ALICE = {"X-Knotlab-Labeler": "alice"}
BOB = {"X-Knotlab-Labeler": "bob"}
START = {"task": "overhand", "seed": 3, "initial_state_from": "library_start", "start_segment": SEGMENTS[0]}


@pytest.fixture
def lab(make_client: ClientFactory, tiny_library: Path) -> TestClient:
    client = make_client(**labeling_settings(tiny_library, viser_enabled=False))
    for name in ("alice", "bob"):
        assert client.post("/api/labelers", json={"name": name}).status_code == 201
    return client


def _dump(db_url: str, *tables: str) -> dict[str, Any]:
    """Every row of the labeling tables (arrays as bytes), to check that a request changed nothing."""
    engine = create_engine(db_url)
    try:
        with engine.connect() as connection:
            return {table: connection.execute(text(f"SELECT * FROM {table} ORDER BY id")).all()
                    for table in tables or ("executions", "steps", "candidates", "failure_states", "step_reviews")}
    finally:
        engine.dispose()


def _sse_until_idle(client: TestClient, execution_id: int) -> list[tuple[str, dict]]:
    events = []
    with client.stream("GET", f"/api/executions/{execution_id}/events?stop_when_idle=true") as response:
        assert response.status_code == 200 and response.headers["content-type"].startswith("text/event-stream")
        event = None
        for line in response.iter_lines():
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: "):
                events.append((event, json.loads(line[6:])))
    return events


@pytest.mark.slow  # 35 s: three steps of real simulations (the default suite's 15-minute budget)
def test_full_execution_to_the_knot(lab: TestClient, db_url: str, tmp_path: Path) -> None:
    created = lab.post("/api/executions", json=START, headers=ALICE)
    assert created.status_code == 201, created.text
    execution = created.json()
    eid = execution["id"]
    assert execution["status"] == "in_progress" and execution["labeler"] == "alice" and execution["n_steps"] == 1
    current = lab.get(f"/api/executions/{eid}/current").json()
    assert current["step"] == 0 and current["action_limit"] == 5 and current["goal"] == "overhand"
    assert [c["rank"] for c in current["candidates"]] == [0, 1, 2, 3]
    costs = [c["registration_cost"] for c in current["candidates"]]
    assert costs == sorted(costs) and current["candidates"][0]["segment"] == SEGMENTS[0]  # its own start cloud
    assert {c["status"] for c in current["candidates"]} == {"pending"}
    assert len(current["state"]["nodes"]) == 71 and len(current["state"]["cloud"]) > 10

    # Step 0 with the event stream: the first candidate, then everything that changes it.
    assert lab.post(f"/api/executions/{eid}/steps/0/simulate", json={"count": 1}, headers=ALICE).json()[
        "queued"] == [SEGMENTS[0]]
    again = lab.post(f"/api/executions/{eid}/steps/0/simulate", json={"count": 1}, headers=ALICE).json()
    assert again["queued"] == [] and again["already"] == [SEGMENTS[0]]  # never simulated twice
    events = _sse_until_idle(lab, eid)
    assert events[0][0] == "snapshot"
    finished = [data for event, data in events if event == "candidate" and data["status"] == "done"]
    assert [c["segment"] for c in finished] == [SEGMENTS[0]] and finished[0]["has_replay"]

    replay = lab.get(f"/api/executions/{eid}/steps/0/candidates/{SEGMENTS[0]}/replay")
    assert replay.status_code == 200
    frames = replay.json()
    assert 2 <= frames["n_frames"] <= 60 and np.shape(frames["rope"]) == (frames["n_frames"], 71, 3)
    assert np.shape(frames["gripper_hmats"]) == (frames["n_frames"], 2, 4, 4)
    assert np.all(np.diff(frames["time"]) > 0)

    for step, segment in enumerate(SEGMENTS[:3]):
        if step > 0:
            lab.post(f"/api/executions/{eid}/steps/{step}/simulate", json={"segments": [segment]}, headers=ALICE)
            wait_for_candidates(lab, eid, {segment})
        version = lab.get(f"/api/executions/{eid}").json()["version"]
        # Steps 1 and 2 committed as unsure (the expert executes them without claiming the best action).
        response = lab.post(f"/api/executions/{eid}/commit", headers=ALICE,
                            json={"step": step, "segment": segment, "expected_version": version, "unsure": step > 0})
        assert response.status_code == 200, response.text
    done = response.json()
    # The knot is there after "thread" (loose); "tighten" is not needed to reach the goal.
    assert done["status"] == "complete" and done["step"] == 3 and done["n_committed"] == 3
    assert done["execution"]["knot_type"] == "overhand" and done["state"]["knot_type"] == "overhand"
    again = lab.post(f"/api/executions/{eid}/commit", json={"step": 2, "segment": SEGMENTS[2]}, headers=ALICE)
    assert again.status_code == 409

    assert [s["unsure"] for s in lab.get(f"/api/executions/{eid}").json()["steps"]] == [False, True, True, False]
    # Undo reopens it at step 2 (and takes back its mark); committing again, sure this time, completes it
    # again (the candidate is simulated).
    undone = lab.post(f"/api/executions/{eid}/undo", headers=ALICE)
    assert undone.status_code == 200 and undone.json()["status"] == "in_progress" and undone.json()["step"] == 2
    assert lab.post(f"/api/executions/{eid}/commit", json={"step": 2, "segment": SEGMENTS[2]},
                    headers=ALICE).json()["status"] == "complete"

    factory = create_session_factory(create_engine(db_url))
    with factory() as session:
        row = session.get_one(Execution, eid)
        steps = session.query(Step).filter_by(execution_id=eid).order_by(Step.index).all()
        assert row.status == "complete" and row.labeler.name == "alice" and row.library.n_segments == 4
        assert [s.action for s in steps] == [*SEGMENTS[:3], None]
        assert [s.result_is_knot for s in steps] == [False, False, True, None]
        assert [s.unsure for s in steps] == [False, True, False, False]
        assert all(s.labeler.name == "alice" for s in steps[:3]) and steps[3].labeler is None
        for before, after in zip(steps[:-1], steps[1:], strict=True):
            chosen = next(c for c in before.candidates if c.segment_name == before.action)
            assert chosen.sim_status == "done" and np.array_equal(chosen.outcome_state, after.state)
            assert chosen.replay_rope.dtype == np.float32
            # the action's frames, then (the loose knot was the goal: pulled) the pull test's
            assert (chosen.pull_replay_from is not None) == bool(before.result_is_knot)
            n_action = chosen.pull_replay_from or chosen.replay_rope.shape[0]
            assert n_action <= 60 and chosen.replay_rope.shape[0] - n_action <= 30
            assert chosen.replay_grippers.shape[1:] == (2, 4, 4) and chosen.replay_opening.shape[1] == 2
        assert session.query(Candidate).filter(Candidate.sim_status == "done").count() == 3

    exported = lab.get("/api/exports/labels.h5")
    assert exported.status_code == 200, exported.text
    path = tmp_path / "labels.h5"
    path.write_bytes(exported.content)
    with h5py.File(path) as h5:
        groups = sorted(k for k in h5 if not k.startswith("f"))
        assert groups == [f"{eid}-{i:02d}" for i in range(3)]
        assert [h5[g]["action"].asstr()[()] for g in groups] == SEGMENTS[:3]
        assert [int(h5[g]["knot"][()]) for g in groups] == [0, 0, 1]
        assert h5[groups[0]].attrs["labeler"] == "alice"
        assert [int(h5[g].attrs["unsure"]) for g in groups] == [0, 1, 0]


def test_bad_input_concurrent_labelers_and_two_tabs(lab: TestClient, db_url: str) -> None:
    a = lab.post("/api/executions", json=START, headers=ALICE).json()["id"]
    b = lab.post("/api/executions", json=START, headers=BOB).json()["id"]

    before = _dump(db_url)
    bad = [
        (lab.get("/api/executions/999/current"), 404),
        (lab.post("/api/executions", json={"task": "bowline"}, headers=ALICE), 422),
        (lab.post("/api/executions", json={"task": "figure_eight"}, headers=ALICE), 422),  # no library
        (lab.post("/api/executions", content=b"{not json", headers={**ALICE, "content-type": "application/json"}),
         400),
        (lab.post(f"/api/executions/{a}/steps/0/simulate", json={"count": 0}, headers=ALICE), 422),
        (lab.post(f"/api/executions/{a}/steps/0/simulate", json={"count": 5}, headers=ALICE), 422),
        (lab.post(f"/api/executions/{a}/steps/0/simulate", json={"segments": ["demo9-seg00"]}, headers=ALICE),
         404),
        (lab.post(f"/api/executions/{a}/steps/1/simulate", json={"count": 1}, headers=ALICE), 404),
        (lab.post(f"/api/executions/{a}/steps/0/simulate", json={"count": 1}), 400),  # no labeler
        (lab.post(f"/api/executions/{a}/commit", json={"step": 0, "segment": SEGMENTS[0]}, headers=ALICE), 422),
        (lab.post(f"/api/executions/{a}/commit", json={"step": 0, "segment": "nope"}, headers=ALICE), 404),
        (lab.post(f"/api/executions/{a}/commit", json={"step": 0, "segment": SEGMENTS[0], "unsure": "perhaps"},
                  headers=ALICE), 422),
        (lab.post(f"/api/executions/{a}/commit", json={"step": 1, "segment": SEGMENTS[0]}, headers=ALICE), 404),
        (lab.post(f"/api/executions/{a}/commit", json={"step": 0, "segment": SEGMENTS[0], "expected_version": 99},
                  headers=ALICE), 409),
        (lab.post(f"/api/executions/{a}/undo", headers=ALICE), 409),
        (lab.get(f"/api/executions/{a}/steps/0/candidates/{SEGMENTS[0]}/replay"), 409),
    ]
    for response, code in bad:
        assert response.status_code == code, (response.request.url, response.text)
        assert response.json()["detail"]
    assert "mark the state" not in bad[9][0].json()["detail"] and "simulate it first" in bad[9][0].json()["detail"]
    assert _dump(db_url) == before

    for eid, who in ((a, ALICE), (b, BOB)):
        lab.post(f"/api/executions/{eid}/steps/0/simulate", json={"count": 1}, headers=who)
    wait_for_candidates(lab, a, {SEGMENTS[0]})
    wait_for_candidates(lab, b, {SEGMENTS[0]})
    candidate_of_a = lab.get(f"/api/executions/{a}/current").json()["candidates"][0]

    # Alice in two tabs commits A; Bob commits B; all at the same time.
    barrier = threading.Barrier(3)
    results: dict[str, int] = {}

    def commit(name: str, eid: int, who: dict[str, str]) -> None:
        barrier.wait()
        results[name] = lab.post(f"/api/executions/{eid}/commit", json={"step": 0, "segment": SEGMENTS[0]},
                                 headers=who).status_code

    threads = [threading.Thread(target=commit, args=args) for args in
               (("a1", a, ALICE), ("a2", a, ALICE), ("b", b, BOB))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert sorted([results["a1"], results["a2"]]) == [200, 409] and results["b"] == 200
    for eid, who in ((a, "alice"), (b, "bob")):
        execution = lab.get(f"/api/executions/{eid}").json()
        assert execution["n_committed"] == 1 and execution["n_steps"] == 2
        assert execution["steps"][0]["labeler"] == who and execution["steps"][0]["action"] == SEGMENTS[0]

    before = _dump(db_url)
    stale = [
        # A candidate of another execution's state.
        (lab.post(f"/api/executions/{b}/commit",
                  json={"step": 1, "segment": SEGMENTS[1], "candidate_id": candidate_of_a["id"]}, headers=BOB), 422),
        (lab.post(f"/api/executions/{b}/commit", json={"step": 0, "segment": SEGMENTS[0]}, headers=BOB), 409),
        (lab.post(f"/api/executions/{b}/failure", json={"step": 0}, headers=BOB), 409),
        (lab.post(f"/api/executions/{b}/resample", headers=BOB), 409),
    ]
    for response, code in stale:
        assert response.status_code == code, response.text
    assert "belongs to step 0 of execution" in stale[0][0].json()["detail"]
    assert _dump(db_url) == before

    # Failure, undo of it, skip, undo of that.
    failed = lab.post(f"/api/executions/{b}/failure", json={"step": 1}, headers=BOB).json()
    assert failed["status"] == "failed"
    assert lab.post(f"/api/executions/{b}/commit", json={"step": 1, "segment": SEGMENTS[1]},
                    headers=BOB).status_code == 409
    assert lab.post(f"/api/executions/{b}/undo", headers=BOB).json()["status"] == "in_progress"
    assert lab.post(f"/api/executions/{b}/skip", headers=BOB).json()["status"] == "abandoned"
    assert lab.post(f"/api/executions/{b}/undo", headers=BOB).json()["status"] == "in_progress"
    reviewed = lab.post(f"/api/executions/{b}/steps/0/review", json={"verdict": "accepted"}, headers=ALICE)
    assert reviewed.status_code == 200 and reviewed.json()["review_state"] == "accepted"
    assert lab.post(f"/api/executions/{b}/undo", headers=BOB).json()["step"] == 0  # the commit
    # Its review judged the undone action: it goes with it (the next commit is reviewed afresh).
    assert lab.get(f"/api/executions/{b}/steps/0/review").status_code == 409
    assert _dump(db_url, "step_reviews")["step_reviews"] == []
    resampled = lab.post(f"/api/executions/{b}/resample", json={"seed": 11}, headers=BOB).json()
    assert resampled["execution"]["seed"] == 11 and resampled["step"] == 0
    assert {c["status"] for c in resampled["candidates"]} == {"pending"}  # old outcomes are gone


def test_candidates_show_the_newest_models_q_values(lab: TestClient, tiny_library: Path) -> None:
    from core.demos.library import read_library
    from core.learning.features import FeatureExtractor
    from core.learning.mmqe import MMQEParams
    from core.learning.qmodel import QModel
    from db.models import Library, TrainedModel

    eid = lab.post("/api/executions", json=START, headers=ALICE).json()["id"]
    before = lab.get(f"/api/executions/{eid}/current").json()["candidates"]
    assert all(c["q_value"] is None and not c["model_pick"] for c in before)  # no model yet

    library = read_library(tiny_library)
    extractor = FeatureExtractor(library, "bias_cost")
    # A model that prefers the third segment whatever the state: its bias weight dominates.
    weights = np.zeros(len(extractor.feature_names))
    weights[2] = 5.0
    model = QModel(weights, tuple(extractor.feature_names), MMQEParams(), provenance={"features": extractor.spec()})
    with lab.app.state.session_factory() as session:
        library_id = session.query(Library.id).one()[0]
        session.add(TrainedModel(task="overhand", feature_set="bias_cost", C=100.0, D=1.0, weights=weights,
                                 parameters={"qmodel": model.to_dict()}, library_id=library_id))
        session.commit()
    after = lab.get(f"/api/executions/{eid}/current").json()["candidates"]
    assert all(isinstance(c["q_value"], float) for c in after)
    assert [c["segment"] for c in after if c["model_pick"]] == [SEGMENTS[2]]
    best = max(after, key=lambda c: c["q_value"])
    assert best["segment"] == SEGMENTS[2]
