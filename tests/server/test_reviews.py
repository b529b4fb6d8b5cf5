"""Reviews (issue 20): a second labeller accepts or rejects a committed step with a reason; the queue,
the per-task counts, the export's and the train job's ``reviewed`` filter, and refused reviews (4xx,
nothing stored). On the sample rows: overhand e1 (alice, complete, 3 steps), e2 (bob, in progress, 2 of
3 committed), figure-eight e3 (bob, complete, 4 steps)."""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any

import h5py
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from cli import export as export_cli
from db.export import label_set_from_db
from db.models import StepReview, TrainedModel
from tests.db.sample_data import populate
from tests.server.conftest import ClientFactory, wait_for_job

ALICE = {"X-Knotlab-Labeler": "alice"}
BOB = {"X-Knotlab-Labeler": "bob"}
CAROL = {"X-Knotlab-Labeler": "carol"}
BIG = 2**70  # beyond SQLite's INTEGER


@pytest.fixture
def sample(make_client: ClientFactory) -> tuple[TestClient, list[int]]:
    """The sample rows, and carol (a third labeller with no steps); no library: nothing simulates."""
    client = make_client(library_paths=(), prepare_ahead=False, auto_simulate=0, sim_workers=1, viser_enabled=False)
    with client.app.state.session_factory() as session:
        executions = populate(session).executions
    assert client.post("/api/labelers", json={"name": "carol"}).status_code == 201
    return client, executions


def _review(client: TestClient, execution_id: int, step: int, who: dict[str, str], verdict: str,
            reason: str | None = None) -> Any:
    return client.post(f"/api/executions/{execution_id}/steps/{step}/review", headers=who,
                       json={"verdict": verdict, "reason": reason})


def _n_reviews(client: TestClient) -> int:
    with client.app.state.session_factory() as session:
        return session.scalar(select(func.count()).select_from(StepReview)) or 0


def test_a_rejection_is_stored_with_its_reason_and_leaves_the_reviewers_queue(sample) -> None:  # type: ignore[no-untyped-def]
    client, (e1, e2, e3) = sample
    queue = client.get("/api/reviews", params={"reviewer": "bob", "status": "unreviewed"}).json()
    # bob's queue: alice's steps only, oldest commit first
    items = [(i["execution_id"], i["step"], i["labeler"]) for i in queue["items"]]
    assert items == [(e1, k, "alice") for k in range(3)]
    assert queue["total"] == 3

    response = _review(client, e1, 1, BOB, "rejected", "  seg01 drops the end; seg02 was simulated to tie it  ")
    assert response.status_code == 200, response.text
    detail = response.json()
    assert detail["review_state"] == "rejected" and (detail["n_accepted"], detail["n_rejected"]) == (0, 1)
    assert [(r["reviewer"], r["verdict"], r["reason"]) for r in detail["reviews"]] == [
        ("bob", "rejected", "seg01 drops the end; seg02 was simulated to tie it")]
    assert detail["labeler"] == "alice" and detail["goal"] == "overhand" and len(detail["candidates"]) == 4
    assert client.get(f"/api/executions/{e1}/steps/1/review").json() == detail

    queue = client.get("/api/reviews", params={"reviewer": "bob", "status": "unreviewed"}).json()
    assert [(i["execution_id"], i["step"]) for i in queue["items"]] == [(e1, 0), (e1, 2)]
    rejected = client.get("/api/reviews", params={"status": "rejected", "task": "overhand"}).json()
    assert [(i["execution_id"], i["step"], i["review_state"]) for i in rejected["items"]] == [(e1, 1, "rejected")]
    # alice's queue holds bob's steps of both tasks, none of her own
    alices = client.get("/api/reviews", params={"reviewer": "alice", "limit": 500}).json()
    assert {i["labeler"] for i in alices["items"]} == {"bob"} and alices["total"] == 6
    counts = client.get("/api/reviews/counts").json()
    assert counts == [{"task": "figure_eight", "accepted": 0, "rejected": 0, "unreviewed": 4},
                      {"task": "overhand", "accepted": 0, "rejected": 1, "unreviewed": 4}]


def test_a_later_review_replaces_the_reviewers_verdict_and_any_rejection_wins(sample) -> None:  # type: ignore[no-untyped-def]
    client, (e1, _, _) = sample
    assert _review(client, e1, 0, BOB, "rejected", "wrong grasp").status_code == 200
    accepted = _review(client, e1, 0, BOB, "accepted")
    assert accepted.status_code == 200
    assert accepted.json()["review_state"] == "accepted"
    reviews = [(r["reviewer"], r["verdict"], r["reason"]) for r in accepted.json()["reviews"]]
    assert reviews == [("bob", "accepted", None)]
    assert _n_reviews(client) == 1
    carol = _review(client, e1, 0, CAROL, "rejected", "misses the crossing")
    assert carol.json()["review_state"] == "rejected"
    assert (carol.json()["n_accepted"], carol.json()["n_rejected"]) == (1, 1)
    assert _n_reviews(client) == 2


@pytest.mark.parametrize(
    ("path", "who", "body", "code", "words"),
    [
        ("{e1}/steps/0/review", ALICE, {"verdict": "accepted"}, 409, ("alice committed step 0", "second labeller")),
        ("{e2}/steps/2/review", ALICE, {"verdict": "accepted"}, 409, ("not committed",)),
        ("{e1}/steps/9/review", BOB, {"verdict": "accepted"}, 404, ("has no step 9",)),
        ("999999/steps/0/review", BOB, {"verdict": "accepted"}, 404, ("execution 999999 not found",)),
        (f"{BIG}/steps/0/review", BOB, {"verdict": "accepted"}, 422, ("execution_id",)),
        (f"{{e1}}/steps/{BIG}/review", BOB, {"verdict": "accepted"}, 422, ("step",)),
        ("{e1}/steps/-1/review", BOB, {"verdict": "accepted"}, 422, ("step",)),
        ("{e1}/steps/0/review", BOB, {"verdict": "maybe"}, 422, ("verdict",)),
        ("{e1}/steps/0/review", BOB, {"verdict": "rejected"}, 422, ("a rejection needs a reason",)),
        ("{e1}/steps/0/review", BOB, {"verdict": "rejected", "reason": "   "}, 422, ("a rejection needs a reason",)),
        ("{e1}/steps/0/review", BOB, {"verdict": "rejected", "reason": "x" * 2001}, 422, ("reason",)),
        ("{e1}/steps/0/review", BOB, {"verdict": "accepted", "score": 3}, 422, ("Extra inputs",)),
        ("{e1}/steps/0/review", {}, {"verdict": "accepted"}, 400, ("must name its labeler",)),
        ("{e1}/steps/0/review", {"X-Knotlab-Labeler": "mallory"}, {"verdict": "accepted"}, 403, ("unknown labeler",)),
    ],
)
def test_refused_reviews_say_why_and_store_nothing(  # type: ignore[no-untyped-def]
        sample, path: str, who: dict[str, str], body: dict[str, Any], code: int, words: tuple[str, ...]) -> None:
    client, (e1, e2, _) = sample
    response = client.post("/api/executions/" + path.format(e1=e1, e2=e2), headers=who, json=body)
    assert response.status_code == code, response.text
    detail = response.json()["detail"]
    assert all(word in detail for word in words), detail
    assert _n_reviews(client) == 0
    assert _review(client, e1, 1, BOB, "accepted").status_code == 200  # the same client is served normally


@pytest.mark.parametrize(
    ("params", "words"),
    [({"status": "maybe"}, ("status",)), ({"reviewer": "mallory"}, ("unknown reviewer 'mallory'",)),
     ({"offset": BIG}, ("offset",)), ({"limit": 0}, ("limit",)), ({"task": "t" * 65}, ("task",))],
)
def test_a_bad_queue_query_is_a_clear_422(sample, params: dict[str, Any], words: tuple[str, ...]) -> None:  # type: ignore[no-untyped-def]
    client, _ = sample
    response = client.get("/api/reviews", params=params)
    assert response.status_code == 422, response.text
    assert all(word in response.json()["detail"] for word in words), response.json()["detail"]


def _export(client: TestClient, reviewed: str) -> dict[str, str]:
    """group name -> its review attr, of the export with ``reviewed``."""
    response = client.get("/api/exports/labels.h5", params={"reviewed": reviewed})
    assert response.status_code == 200, response.text
    with h5py.File(io.BytesIO(response.content), "r") as h5:
        steps = {name: str(h5[name].attrs["review"]) for name in h5 if not name.startswith("f")}
        assert h5.attrs["n_steps"] == len(steps)
        return steps


def test_the_export_keeps_the_reviewed_steps_and_cuts_a_run_at_its_first_excluded_step(sample) -> None:  # type: ignore[no-untyped-def]
    client, (e1, e2, e3) = sample
    assert _review(client, e1, 0, BOB, "accepted").status_code == 200
    assert _review(client, e1, 1, BOB, "rejected", "drops the end").status_code == 200
    for step in range(4):
        assert _review(client, e3, step, ALICE, "accepted").status_code == 200
    assert _review(client, e3, 2, CAROL, "accepted", "fine").status_code == 200

    everything = _export(client, "all")
    assert len(everything) == 9 and everything[f"{e1}-01"] == "rejected" and everything[f"{e1}-02"] == ""
    assert everything[f"{e1}-00"] == everything[f"{e3}-03"] == "accepted" and everything[f"{e2}-00"] == ""
    # e1 is cut before its rejected step 1: step 2 (unreviewed) would follow a hole in the chain
    assert set(_export(client, "accepted")) == {f"{e1}-00"} | {f"{e3}-{k:02d}" for k in range(4)}
    assert set(_export(client, "not_rejected")) == ({f"{e1}-00", f"{e2}-00", f"{e2}-01"}
                                                    | {f"{e3}-{k:02d}" for k in range(4)})
    with client.app.state.session_factory() as session:
        runs = {r.execution_id: r for r in label_set_from_db(session, reviewed="accepted").runs}
    assert set(runs) == {e1, e3}
    assert not runs[e1].reached_goal and runs[e1].status == "complete"  # cut: chain equalities only
    assert runs[e3].reached_goal and [s.review for s in runs[e3].steps] == ["accepted"] * 4
    assert client.get("/api/exports/labels.h5", params={"reviewed": "mostly"}).status_code == 422


def test_the_train_job_trains_on_the_reviewed_labels_only(sample) -> None:  # type: ignore[no-untyped-def]
    client, (e1, _, _) = sample
    kinds = {k["name"]: k for k in client.get("/api/jobs/kinds").json()}
    assert kinds["train"]["params_schema"]["properties"]["reviewed"]["enum"] == ["all", "accepted", "not_rejected"]

    def train(reviewed: str) -> dict[str, Any]:
        job = client.post("/api/jobs", headers=ALICE,
                          json={"kind": "train", "params": {"task": "overhand", "reviewed": reviewed}})
        assert job.status_code == 201, job.text
        assert job.json()["params"]["reviewed"] == reviewed
        return wait_for_job(client, job.json()["id"], {"succeeded", "failed", "cancelled", "interrupted"}, timeout=120)

    # No step accepted yet: nothing to train on (e1, the one complete overhand run, is left out).
    refused = train("accepted")
    assert refused["status"] == "failed"
    assert "no complete overhand executions with accepted first steps" in refused["message"], refused["message"]
    # Once e1's first step is accepted, e1 is trained on up to its unreviewed step 1: one state, no goal.
    assert _review(client, e1, 0, BOB, "accepted").status_code == 200
    trained = train("accepted")
    assert trained["status"] == "succeeded", (trained["message"], trained["error"])
    assert trained["result"]["n_executions"] == 1 and trained["result"]["n_states"] == 1
    with client.app.state.session_factory() as session:
        model = session.get_one(TrainedModel, trained["result"]["model_id"])
        assert model.label_snapshot["reviewed"] == "accepted" and model.label_snapshot["execution_ids"] == [e1]
        assert model.n_labelled_steps == 1 and model.name.endswith("(all, accepted)")
    rejected_first = _review(client, e1, 0, CAROL, "rejected", "wrong end")
    assert rejected_first.status_code == 200
    assert "no complete overhand executions" in train("not_rejected")["message"]
    bad = client.post("/api/jobs", headers=ALICE, json={"kind": "train", "params": {"task": "overhand",
                                                                                    "reviewed": "some"}})
    assert bad.status_code == 422 and "reviewed" in bad.json()["detail"]


def test_cli_export_labels_takes_the_reviewed_filter(sample, db_url: str, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    client, (_, _, e3) = sample
    assert _review(client, e3, 0, ALICE, "accepted").status_code == 200
    assert _review(client, e3, 1, ALICE, "rejected", "drops the loop").status_code == 200
    parser = argparse.ArgumentParser(prog="knotlab")
    export_cli.register(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "accepted.h5"
    args = parser.parse_args(["export", "labels", "--db", db_url, "--out", str(out), "--reviewed", "accepted"])
    assert args.func(args) == 0
    assert "1 labelled steps from 1 executions" in capsys.readouterr().out
    with h5py.File(out, "r") as h5:
        assert [name for name in h5 if not name.startswith("f")] == [f"{e3}-00"]
        assert h5[f"{e3}-00"].attrs["review"] == "accepted"
    with pytest.raises(SystemExit):
        parser.parse_args(["export", "labels", "--db", db_url, "--out", str(out), "--reviewed", "some"])
