"""How a new execution's start is chosen besides at random, on the real simulator and the four-segment
test library: order agreement offers bob the start state alice labelled (and their agreement is
counted), order active the start of a pool where a model is least sure; bad orders are refused."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select, text
from sqlalchemy.orm import Session

from db.models import Execution, Library, TrainedModel
from tests.server.conftest import ClientFactory, labeling_settings, wait_for_candidates
from tests.tiny_library import SEGMENTS

ALICE = {"X-Knotlab-Labeler": "alice"}
BOB = {"X-Knotlab-Labeler": "bob"}
CAROL = {"X-Knotlab-Labeler": "carol"}
START = {"task": "overhand", "seed": 3, "initial_state_from": "library_start", "start_segment": SEGMENTS[0]}
AGREEMENT = {"task": "overhand", "order": "agreement"}

def _session(client: TestClient) -> Session:
    """A session on the app's database (TestClient types its app as any ASGI callable)."""
    return cast(FastAPI, client.app).state.session_factory()


@pytest.fixture
def lab(make_client: ClientFactory, tiny_library: Path) -> TestClient:
    client = make_client(**labeling_settings(tiny_library, viser_enabled=False))
    for name in ("alice", "bob", "carol"):
        assert client.post("/api/labelers", json={"name": name}).status_code == 201
    return client


def _commit(lab: TestClient, execution_id: int, segment: str, headers: dict[str, str]) -> None:
    simulate = lab.post(f"/api/executions/{execution_id}/steps/0/simulate", json={"segments": [segment]},
                        headers=headers)
    assert simulate.status_code == 200, simulate.text
    wait_for_candidates(lab, execution_id, {segment})
    committed = lab.post(f"/api/executions/{execution_id}/commit", json={"step": 0, "segment": segment},
                         headers=headers)
    assert committed.status_code == 200, committed.text


def _dump(db_url: str) -> dict[str, Any]:
    engine = create_engine(db_url)
    try:
        with engine.connect() as connection:
            return {table: connection.execute(text(f"SELECT * FROM {table} ORDER BY id")).all()
                    for table in ("executions", "steps", "candidates")}
    finally:
        engine.dispose()


@pytest.mark.slow  # two candidate simulations (~25 s on a loaded machine)
def test_bob_is_offered_the_start_alice_labelled_and_their_agreement_is_counted(lab: TestClient) -> None:
    alices = lab.post("/api/executions", json=START, headers=ALICE).json()
    assert alices["start_offer"] is None
    waiting = lab.post("/api/executions", json=AGREEMENT, headers=BOB)  # alice's step 0 is still open
    assert waiting.status_code == 409 and "is waiting for bob" in waiting.json()["detail"]
    _commit(lab, alices["id"], SEGMENTS[0], ALICE)
    assert lab.post("/api/executions", json=AGREEMENT, headers=ALICE).status_code == 409  # her own start

    bobs = lab.post("/api/executions", json=AGREEMENT, headers=BOB)
    assert bobs.status_code == 201, bobs.text
    offer = bobs.json()["start_offer"]
    assert offer["order"] == "agreement" and offer["shared_from_execution"] == alices["id"]
    assert offer["labelled_by"] == ["alice"] and bobs.json()["seed"] == alices["seed"]
    with _session(lab) as session:
        a, b = (session.get_one(Execution, e) for e in (alices["id"], bobs.json()["id"]))
        assert a.start_digest == b.start_digest and np.array_equal(a.initial_state, b.initial_state)
    again = lab.post("/api/executions", json=AGREEMENT, headers=BOB)  # started from it, even if not labelled
    assert again.status_code == 409
    assert lab.get("/api/agreement").json() == []  # bob has not committed yet

    _commit(lab, bobs.json()["id"], SEGMENTS[0], BOB)
    [overhand] = lab.get("/api/agreement").json()
    assert (overhand["task"], overhand["n_shared_states"], overhand["same_action_rate"],
            overhand["same_outcome_rate"]) == ("overhand", 1, 1.0, 1.0)
    assert [(p["labeler_a"], p["labeler_b"]) for p in overhand["pairs"]] == [("alice", "bob")]
    carols = lab.post("/api/executions", json=AGREEMENT, headers=CAROL).json()
    assert carols["start_offer"]["labelled_by"] == ["alice", "bob"]


def _add_model(lab: TestClient, tiny_library: Path, *, task: str = "overhand", qmodel: bool = True) -> int:
    """A bias_cost model whose Q weighs each action's registration cost differently, so that its
    margin between the two best actions depends on the state."""
    from core.demos.library import read_library
    from core.learning.features import FeatureExtractor
    from core.learning.mmqe import MMQEParams
    from core.learning.qmodel import QModel

    extractor = FeatureExtractor(read_library(tiny_library), "bias_cost")
    names = list(extractor.feature_names)
    weights = np.zeros(len(names))
    for k, segment in enumerate(SEGMENTS):
        weights[names.index(f"cost[{segment}]")] = -(1.0 + 0.7 * k)
    model = QModel(weights, tuple(names), MMQEParams(), provenance={"features": extractor.spec()})
    with _session(lab) as session:
        library_id = session.scalar(select(Library.id))
        row = TrainedModel(task=task, feature_set="bias_cost", C=100.0, D=1.0, weights=weights,
                           parameters={"qmodel": model.to_dict()} if qmodel else {}, library_id=library_id)
        session.add(row)
        session.commit()
        return row.id


def _margin(lab: TestClient, execution_id: int) -> float:
    q = sorted(c["q_value"] for c in lab.get(f"/api/executions/{execution_id}/current").json()["candidates"])
    return q[-1] - q[-2]


def test_active_order_offers_the_start_where_the_model_is_least_sure(lab: TestClient, tiny_library: Path) -> None:
    active = {"task": "overhand", "order": "active", "seed": 40, "pool": 4, "initial_state_from": "perturbed"}
    none = lab.post("/api/executions", json=active, headers=ALICE)
    assert none.status_code == 409 and "train one first" in none.json()["detail"]
    model_id = _add_model(lab, tiny_library)
    started = lab.post("/api/executions", json=active, headers=ALICE)
    assert started.status_code == 201, started.text
    offer = started.json()["start_offer"]
    assert offer["order"] == "active" and offer["model_id"] == model_id and offer["seconds"] > 0
    margins = {p["seed"]: p["q_margin"] for p in offer["pool"]}
    assert list(margins) == [40, 41, 42, 43]
    assert len({round(m, 9) for m in margins.values()}) == 4  # the perturbed starts differ
    least = min(margins, key=margins.__getitem__)
    assert started.json()["seed"] == least and offer["q_margin"] == margins[least]
    # The margins are the label page's: its Q-values at each start, drawn the random way with that seed.
    assert _margin(lab, started.json()["id"]) == pytest.approx(margins[least], abs=1e-9)
    for seed in (s for s in margins if s != least):
        plain = lab.post("/api/executions", json={"task": "overhand", "seed": seed, "initial_state_from": "perturbed"},
                         headers=BOB).json()
        assert plain["start_offer"] is None
        assert _margin(lab, plain["id"]) == pytest.approx(margins[seed], abs=1e-9)
    named = lab.post("/api/executions", json={**active, "model_id": model_id, "seed": 41, "pool": 2}, headers=BOB)
    assert named.status_code == 201 and named.json()["seed"] == min((41, 42), key=margins.__getitem__)


def test_bad_orders_are_refused_and_nothing_is_stored(lab: TestClient, tiny_library: Path, db_url: str) -> None:
    other_task = _add_model(lab, tiny_library, task="figure_eight")
    empty = _add_model(lab, tiny_library, qmodel=False)
    before = _dump(db_url)
    cases = [
        ({**AGREEMENT, "seed": 3}, 422, "give no seed"),
        ({**AGREEMENT, "initial_state_from": "library_start"}, 422, "give no seed"),
        ({"task": "overhand", "model_id": 1}, 422, "only with order 'active'"),
        ({"task": "overhand", "order": "agreement", "pool": 4}, 422, "only with order 'active'"),
        ({"task": "overhand", "order": "active", "start_segment": SEGMENTS[0]}, 422, "give no start_segment"),
        ({"task": "overhand", "order": "active", "pool": 1}, 422, "body.pool"),
        ({"task": "overhand", "order": "active", "pool": 33}, 422, "body.pool"),
        ({"task": "overhand", "order": "active", "model_id": 0}, 422, "body.model_id"),
        ({"task": "overhand", "order": "active", "model_id": 2**63}, 422, "body.model_id"),
        ({"task": "overhand", "order": "sideways"}, 422, "body.order"),
        ({"task": "overhand", "order": "active", "model_id": 999}, 404, "model 999 not found"),
        ({"task": "overhand", "order": "active", "model_id": other_task}, 422, "trained for task 'figure_eight'"),
        ({"task": "overhand", "order": "active", "model_id": empty}, 422, "has no Q-model"),
        (AGREEMENT, 409, "is waiting for alice"),
        ({"task": "granny", "order": "agreement"}, 422, "unknown task"),
    ]
    for body, code, message in cases:
        response = lab.post("/api/executions", json=body, headers=ALICE)
        assert response.status_code == code and message in response.json()["detail"], (body, response.text)
    assert _dump(db_url) == before
