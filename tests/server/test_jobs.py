"""Job lifecycle through the API with the real worker and real job processes."""

from __future__ import annotations

import time

from fastapi.testclient import TestClient
from sqlalchemy import func, select

from db.models import Job
from tests.server.conftest import ClientFactory, wait_for_job

FINISHED = {"succeeded", "failed", "cancelled", "interrupted"}


def _submit(client: TestClient, headers: dict[str, str], kind: str, **params: object) -> dict:
    response = client.post("/api/jobs", json={"kind": kind, "params": params}, headers=headers)
    assert response.status_code == 201, response.text
    return response.json()


def _n_jobs(client: TestClient) -> int:
    with client.app.state.session_factory() as session:
        return session.scalar(select(func.count()).select_from(Job))


def test_job_succeeds_with_progress(client: TestClient, alice: dict[str, str]) -> None:
    job = _submit(client, alice, "test_sum", numbers=[1, 2, 3, 4, 5], step_seconds=0.25)
    assert job["status"] == "queued" and job["created_by"] == "alice"
    assert job["params"] == {"numbers": [1.0, 2.0, 3.0, 4.0, 5.0], "step_seconds": 0.25, "fail_at": None}
    seen_progress = set()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        current = client.get(f"/api/jobs/{job['id']}").json()
        if current["status"] == "running" and 0 < current["progress"] < 1:
            seen_progress.add((current["progress"], current["message"]))
        if current["status"] in FINISHED:
            break
        time.sleep(0.05)
    assert current["status"] == "succeeded", current
    assert current["result"] == {"sum": 15.0, "n": 5}
    assert current["progress"] == 1.0 and current["message"] == "added 5 of 5"
    assert current["error"] is None
    assert current["started_at"] <= current["finished_at"]
    assert any(message.startswith("added ") for _, message in seen_progress), seen_progress
    with client.app.state.session_factory() as session:
        assert session.get_one(Job, job["id"]).worker_pid is not None


def test_failed_job_records_the_error(client: TestClient, alice: dict[str, str]) -> None:
    job = _submit(client, alice, "test_sum", numbers=[1, 2, 3], fail_at=1)
    done = wait_for_job(client, job["id"], FINISHED)
    assert done["status"] == "failed"
    assert "ValueError: asked to fail at item 1" in done["error"]
    assert "Traceback" in done["error"]
    assert done["message"] == "failed: ValueError: asked to fail at item 1"
    assert done["result"] is None


def test_cancel_running_job(client: TestClient, alice: dict[str, str]) -> None:
    job = _submit(client, alice, "test_sum", numbers=list(range(100)), step_seconds=0.1)
    wait_for_job(client, job["id"], {"running"})
    cancelled = client.post(f"/api/jobs/{job['id']}/cancel", headers=alice)
    assert cancelled.status_code == 200 and cancelled.json()["cancel_requested"] is True
    done = wait_for_job(client, job["id"], FINISHED)
    assert done["status"] == "cancelled" and done["message"] == "cancelled"
    assert done["progress"] < 1.0
    again = client.post(f"/api/jobs/{job['id']}/cancel", headers=alice)
    assert again.status_code == 409
    assert again.json()["detail"] == (
        f"job {job['id']} is already cancelled; only queued or running jobs can be cancelled"
    )


def test_cancel_queued_job_and_unresponsive_job(make_client: ClientFactory) -> None:
    client = make_client(job_cancel_grace_seconds=1.0)
    client.post("/api/labelers", json={"name": "alice"})
    alice = {"X-Knotlab-Labeler": "alice"}
    # Concurrency 1: the silent sleeper holds the worker, the second job waits in the queue.
    sleeper = _submit(client, alice, "test_sleep", seconds=30)
    queued = _submit(client, alice, "test_sum", numbers=[1])
    wait_for_job(client, sleeper["id"], {"running"})
    response = client.post(f"/api/jobs/{queued['id']}/cancel", headers=alice)
    assert response.status_code == 200
    assert response.json()["status"] == "cancelled" and response.json()["started_at"] is None
    # The sleeper never reports progress: it is killed after the grace period (1 s here).
    start = time.monotonic()
    assert client.post(f"/api/jobs/{sleeper['id']}/cancel", headers=alice).status_code == 200
    done = wait_for_job(client, sleeper["id"], FINISHED, timeout=15)
    assert done["status"] == "cancelled"
    assert "without responding" in done["message"]
    assert time.monotonic() - start < 10


def test_rerun(client: TestClient, alice: dict[str, str]) -> None:
    failed = wait_for_job(client, _submit(client, alice, "test_sum", numbers=[1, 2], fail_at=0)["id"], FINISHED)
    response = client.post(f"/api/jobs/{failed['id']}/rerun", headers=alice)
    assert response.status_code == 201
    rerun = response.json()
    assert rerun["rerun_of_id"] == failed["id"] and rerun["id"] != failed["id"]
    assert rerun["params"] == failed["params"] and rerun["status"] == "queued"
    # Same params, so it fails the same way: a rerun is a faithful repeat.
    assert wait_for_job(client, rerun["id"], FINISHED)["status"] == "failed"
    ok = wait_for_job(client, _submit(client, alice, "test_sum", numbers=[2])["id"], FINISHED)
    refused = client.post(f"/api/jobs/{ok['id']}/rerun", headers=alice)
    assert refused.status_code == 409
    assert "only cancelled, failed, interrupted jobs can be rerun" in refused.json()["detail"]


def test_bad_job_requests_change_nothing(client: TestClient, alice: dict[str, str]) -> None:
    before = _n_jobs(client)
    cases = [
        (
            {"kind": "test_sum", "params": {"numbers": []}},
            422,
            "invalid params for job kind 'test_sum': body.params.numbers",
        ),
        ({"kind": "test_sum", "params": {"numbers": [1], "step_seconds": 99}}, 422, "step_seconds"),
        ({"kind": "test_sum", "params": {"numbers": [1], "typo": 1}}, 422, "body.params.typo: Extra inputs"),
        ({"kind": "no_such_kind"}, 422, "unknown job kind 'no_such_kind' (known: "),
        ({"kind": "test_sum", "params": {"numbers": [1]}, "after_job_id": 12345}, 404, "job 12345 not found"),
        ({"kind": "test_sum", "parms": {}}, 422, "body.parms: Extra inputs are not permitted"),
        ({"params": {}}, 422, "body.kind: Field required"),
    ]
    for body, code, message in cases:
        response = client.post("/api/jobs", json=body, headers=alice)
        assert response.status_code == code, (body, response.text)
        assert message in response.json()["detail"], (body, response.json())
    malformed = client.post(
        "/api/jobs", content=b'{"kind": "test_sum", ', headers={**alice, "Content-Type": "application/json"}
    )
    assert malformed.status_code == 400 and malformed.json()["detail"].startswith("malformed JSON body")
    assert client.post("/api/jobs", json={"kind": "test_sum", "params": {"numbers": [1]}}).status_code == 400
    unknown = client.post(
        "/api/jobs", json={"kind": "test_sum", "params": {"numbers": [1]}}, headers={"X-Knotlab-Labeler": "mallory"}
    )
    assert unknown.status_code == 403 and "unknown labeler 'mallory'" in unknown.json()["detail"]
    for path in ("/api/jobs/999", "/api/jobs/999/cancel", "/api/jobs/999/rerun"):
        response = client.get(path) if path.endswith("999") else client.post(path, headers=alice)
        assert response.status_code == 404 and response.json()["detail"] == "job 999 not found"
    assert client.get("/api/jobs/abc").status_code == 422
    assert client.get("/api/jobs?status=bogus").status_code == 422
    assert client.get("/api/jobs?limit=501").status_code == 422
    assert _n_jobs(client) == before


def test_dependent_job_waits_and_is_cancelled_when_its_prerequisite_fails(
    client: TestClient, alice: dict[str, str]
) -> None:
    train = _submit(client, alice, "test_train", task="overhand", seconds=0.3)
    evaluate = client.post(
        "/api/jobs",
        json={
            "kind": "test_evaluate",
            "params": {"task": "overhand", "model_from_job_id": train["id"]},
            "after_job_id": train["id"],
        },
        headers=alice,
    ).json()
    done = wait_for_job(client, evaluate["id"], FINISHED)
    assert done["status"] == "succeeded", done
    train_done = client.get(f"/api/jobs/{train['id']}").json()
    assert done["result"]["evaluated_model"] == 1000 + train["id"]
    assert done["started_at"] >= train_done["finished_at"]

    failing = _submit(client, alice, "test_sum", numbers=[1], fail_at=0)
    dependent = client.post(
        "/api/jobs",
        json={"kind": "test_sum", "params": {"numbers": [1]}, "after_job_id": failing["id"]},
        headers=alice,
    ).json()
    done = wait_for_job(client, dependent["id"], FINISHED)
    assert done["status"] == "cancelled"
    assert done["message"] == f"cancelled: prerequisite job {failing['id']} is failed"


def test_list_jobs_and_kinds(client: TestClient, alice: dict[str, str]) -> None:
    ids = [_submit(client, alice, "test_sum", numbers=[k])["id"] for k in range(3)]
    for job_id in ids:
        wait_for_job(client, job_id, FINISHED)
    page = client.get("/api/jobs", params={"limit": 2}).json()
    assert page["total"] == 3 and [j["id"] for j in page["items"]] == ids[::-1][:2]
    assert client.get("/api/jobs", params={"status": "succeeded", "kind": "test_sum"}).json()["total"] == 3
    assert client.get("/api/jobs", params={"status": "failed"}).json()["total"] == 0
    kinds = {k["name"]: k for k in client.get("/api/jobs/kinds").json()}
    assert {"test_sum", "test_sleep", "test_train", "test_evaluate"} <= set(kinds)
    assert kinds["test_sum"]["params_schema"]["properties"]["numbers"]["type"] == "array"
    assert kinds["test_sum"]["description"] == "Adds numbers one at a time, reporting progress after each."


def test_shutdown_interrupts_running_jobs(make_client: ClientFactory) -> None:
    first = make_client()
    first.post("/api/labelers", json={"name": "alice"})
    job = _submit(first, {"X-Knotlab-Labeler": "alice"}, "test_sum", numbers=list(range(100)), step_seconds=0.1)
    wait_for_job(first, job["id"], {"running"})
    first.__exit__(None, None, None)  # graceful shutdown: the worker stops the job's process
    with first.app.state.session_factory() as session:
        stopped = session.get_one(Job, job["id"])
        assert stopped.status == "interrupted" and stopped.finished_at is not None
