"""Read-only listings: executions, trained models, evaluation runs."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from db.models import EvaluationEpisode, EvaluationRun, TrainedModel
from tests.db.sample_data import populate


@pytest.fixture
def ids(client: TestClient):  # noqa: ANN201
    with client.app.state.session_factory() as session:  # type: ignore[attr-defined]
        return populate(session)


def test_executions(client: TestClient, ids) -> None:  # noqa: ANN001
    e1, e2, e3 = ids.executions
    page = client.get("/api/executions").json()
    assert page["total"] == 3 and [e["id"] for e in page["items"]] == [e3, e2, e1]
    by_id = {e["id"]: e for e in page["items"]}
    assert by_id[e2]["status"] == "in_progress" and (by_id[e2]["n_steps"], by_id[e2]["n_committed"]) == (3, 2)
    assert by_id[e1]["labeler"] == "alice" and by_id[e1]["library"] == "overhand-v1" and by_id[e1]["version"] == 1
    assert client.get("/api/executions", params={"task": "overhand"}).json()["total"] == 2
    assert client.get("/api/executions", params={"status": "complete"}).json()["total"] == 2
    assert client.get("/api/executions", params={"by": "bob", "task": "figure_eight"}).json()["total"] == 1
    assert client.get("/api/executions", params={"source": "oracle"}).json()["total"] == 0
    detail = client.get(f"/api/executions/{e2}").json()
    assert [s["index"] for s in detail["steps"]] == [0, 1, 2]
    assert [s["action"] is not None for s in detail["steps"]] == [True, True, False]
    assert all(s["n_candidates"] == 4 for s in detail["steps"]) and detail["steps"][0]["labeler"] == "bob"
    missing = client.get("/api/executions/9999")
    assert missing.status_code == 404 and missing.json()["detail"] == "execution 9999 not found"
    bad = client.get("/api/executions", params={"status": "done"})
    assert bad.status_code == 422 and "query.status" in bad.json()["detail"]
    assert client.get("/api/executions", params={"offset": -1}).status_code == 422


def test_models_and_evaluations(client: TestClient, ids) -> None:  # noqa: ANN001
    with client.app.state.session_factory() as session:  # type: ignore[attr-defined]
        model = TrainedModel(
            task="overhand",
            feature_set="bias+regcost",
            C=100.0,
            D=1.0,
            weights=np.array([0.5, -1.5, 2.0]),
            label_snapshot={"execution_ids": ids.executions[:2]},
            n_labelled_steps=5,
            library_id=ids.library,
        )
        run = EvaluationRun(
            policy="reactive",
            task="overhand",
            state_set="evaluation",
            model=model,
            n_episodes=2,
            n_success=1,
            success_rate=0.5,
            wilson_low=0.0945,
            wilson_high=0.9055,
            episodes=[
                EvaluationEpisode(index=0, success=True, n_actions=3, knot_type="trefoil"),
                EvaluationEpisode(index=1, success=False, n_actions=5, failure_cause="misgrasp"),
            ],
        )
        nn = EvaluationRun(
            policy="nearest_neighbour",
            task="figure_eight",
            state_set="evaluation",
            n_episodes=1,
            n_success=0,
            success_rate=0.0,
            wilson_low=0.0,
            wilson_high=0.79,
        )
        session.add_all([run, nn])
        session.commit()
        model_id, run_id = model.id, run.id
    models = client.get("/api/models").json()
    assert models["total"] == 1
    assert models["items"][0]["n_weights"] == 3 and models["items"][0]["library"] == "overhand-v1"
    assert models["items"][0]["n_labelled_executions"] == 2  # the learning curve's x (label_snapshot's executions)
    detail = client.get(f"/api/models/{model_id}").json()
    assert detail["weights"] == [0.5, -1.5, 2.0] and detail["label_snapshot"]["execution_ids"] == ids.executions[:2]
    assert client.get("/api/models", params={"task": "figure_eight"}).json()["total"] == 0
    assert client.get("/api/models/77").status_code == 404
    runs = client.get("/api/evaluations").json()
    assert runs["total"] == 2
    assert client.get("/api/evaluations", params={"model_id": model_id}).json()["items"][0]["id"] == run_id
    assert client.get("/api/evaluations", params={"policy": "nearest_neighbour"}).json()["total"] == 1
    run_detail = client.get(f"/api/evaluations/{run_id}").json()
    assert [e["success"] for e in run_detail["episodes"]] == [True, False]
    assert run_detail["wilson_low"] == 0.0945
    assert client.get("/api/evaluations/77").json()["detail"] == "evaluation run 77 not found"


def test_openapi_documents_every_route(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    operations = [op for path in spec["paths"].values() for op in path.values()]
    assert all(op.get("summary") for op in operations)
    assert len({op["operationId"] for op in operations}) == len(operations)
    job = spec["paths"]["/api/jobs/{job_id}"]["get"]
    assert {"200", "404", "401"} <= set(job["responses"])
    assert "HTTPBearer" in spec["components"]["securitySchemes"]
