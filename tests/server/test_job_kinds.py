"""The learning job kinds (train, evaluate, auto_label) through the API, with the real worker and
job processes, on the four-segment overhand library of tests/core/tiny_library.py."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from db.models import (
    EvaluationEpisode,
    EvaluationRun,
    Execution,
    ExecutionSource,
    ExecutionStatus,
    FailureState,
    Job,
    Step,
    TrainedModel,
)
from server.jobs.auto_label_job import start_seeds
from tests.server.conftest import ClientFactory, wait_for_job

FINISHED = {"succeeded", "failed", "cancelled", "interrupted"}
SEGMENTS = [f"demo0-seg{i:02d}" for i in range(4)]


def _submit(client: TestClient, kind: str, **params: Any) -> dict[str, Any]:
    response = client.post("/api/jobs", json={"kind": kind, "params": params}, headers={"X-Knotlab-Labeler": "alice"})
    assert response.status_code == 201, response.text
    return response.json()


def _app(make_client: ClientFactory, library: Path | None = None) -> TestClient:
    settings: dict[str, Any] = {"auto_simulate": 0, "viser_enabled": False, "sim_workers": 1}
    if library is not None:
        settings["library_paths"] = (("overhand", str(library)),)
    client = make_client(**settings)
    assert client.post("/api/labelers", json={"name": "alice"}).status_code == 201
    return client


def test_kinds_are_listed_and_bad_params_are_refused(make_client: ClientFactory) -> None:
    client = _app(make_client)
    kinds = {k["name"]: k for k in client.get("/api/jobs/kinds").json()}
    assert {"train", "evaluate", "auto_label"} <= set(kinds)
    assert kinds["train"]["params_schema"]["properties"]["source"]["enum"] == ["all", "human", "oracle"]
    cases = [
        ("train", {}, "task: Field required"),
        ("train", {"task": "granny"}, "unknown task 'granny'"),
        ("train", {"task": "overhand", "features": "colour"}, "features"),
        ("train", {"task": "overhand", "C": 0}, "C"),
        ("train", {"task": "overhand", "source": "robot"}, "source"),
        ("train", {"task": "overhand", "typo": 1}, "Extra inputs"),
        ("evaluate", {"task": "overhand", "n": 0}, "n"),
        ("evaluate", {"task": "overhand", "n": 101}, "n"),
        ("evaluate", {"task": "overhand", "states": "test"}, "states"),
        ("evaluate", {"task": "overhand", "policy": "random"}, "policy"),
        ("evaluate", {"task": "overhand", "model_id": 1, "model_from_job_id": 2}, "not both"),
        ("auto_label", {"task": "overhand"}, "n: Field required"),
        ("auto_label", {"task": "overhand", "n": 201}, "n"),
        ("auto_label", {"task": "overhand", "n": 1, "seed": 1000}, "evaluation and holdout"),
        ("auto_label", {"task": "overhand", "n": 1, "labeler": "oracle", "broaden": "4,2"}, "broaden must increase"),
        ("auto_label", {"task": "overhand", "n": 1, "broaden": "two"}, "broaden"),
        ("auto_label", {"task": "overhand", "n": 1, "broaden": "2"}, "options of the oracle labeler"),
        ("auto_label", {"task": "overhand", "n": 1, "labeler": "oracle", "rounds": 3}, "options of the expert"),
        ("auto_label", {"task": "overhand", "n": 1, "labeler": "search"}, "needs guide_model_id"),
        ("auto_label", {"task": "overhand", "n": 1, "labeler": "search", "guide_model_id": 1, "rollouts": 2},
         "rollouts: not options of the search labeler"),
        ("auto_label", {"task": "overhand", "n": 1, "width": 2}, "width: options of the search labeler"),
    ]
    for kind, params, message in cases:
        body = {"kind": kind, "params": params}
        response = client.post("/api/jobs", json=body, headers={"X-Knotlab-Labeler": "alice"})
        assert response.status_code == 422, (kind, params, response.text)
        detail = response.json()["detail"]
        assert f"invalid params for job kind '{kind}'" in detail and message in detail, (kind, params, detail)
    with client.app.state.session_factory() as session:
        assert session.scalar(select(func.count()).select_from(Job)) == 0
    # The retraining contract: train {"task"}; evaluate {"task", "model_from_job_id"}.
    train = _submit(client, "train", task="overhand")
    assert train["params"]["C"] == 100.0 and train["params"]["features"] == "bias_cost"
    evaluate = client.post("/api/jobs", json={"kind": "evaluate", "params": {"task": "overhand",
                                              "model_from_job_id": train["id"]}, "after_job_id": train["id"]},
                           headers={"X-Knotlab-Labeler": "alice"})
    assert evaluate.status_code == 201 and evaluate.json()["params"]["states"] == "holdout"
    # A seedless auto_label gets its seed when enqueued, so that a rerun labels the same starts; the options
    # not given are those of `knotlab label --auto`: the expert in rounds of 30, or the task's search.
    label = _submit(client, "auto_label", task="overhand", n=1)
    assert isinstance(label["params"]["seed"], int)
    assert (label["params"]["labeler"], label["params"]["rounds"]) == ("expert", 30)
    assert client.post(f"/api/jobs/{label['id']}/cancel", headers={"X-Knotlab-Labeler": "alice"}).status_code == 200
    label = _submit(client, "auto_label", task="overhand", n=1, labeler="oracle")
    assert (label["params"]["max_simulations"], label["params"]["broaden"]) == (30, "")
    assert client.post(f"/api/jobs/{label['id']}/cancel", headers={"X-Knotlab-Labeler": "alice"}).status_code == 200
    for params, expected in [({}, (20, "2,4")), ({"max_simulations": 7, "broaden": ""}, (7, ""))]:
        eight = _submit(client, "auto_label", task="figure_eight", n=1, labeler="oracle", **params)
        assert (eight["params"]["max_simulations"], eight["params"]["broaden"]) == expected, eight["params"]
        assert client.post(f"/api/jobs/{eight['id']}/cancel", headers={"X-Knotlab-Labeler": "alice"}).status_code == 200

    # No labels: train fails with a clear message, and its evaluate job is cancelled.
    failed = wait_for_job(client, train["id"], FINISHED, timeout=60)
    assert failed["status"] == "failed", failed
    assert failed["message"] == "failed: JobError: no complete overhand executions to train on: label some first"
    assert wait_for_job(client, evaluate.json()["id"], FINISHED)["status"] == "cancelled"
    missing = _submit(client, "auto_label", task="overhand", n=1, labeler="oracle", guide_model_id=99)
    missing_guide = wait_for_job(client, missing["id"], FINISHED, timeout=60)
    assert missing_guide["message"] == "failed: JobError: guide model 99 not found", missing_guide


def test_start_seeds_are_those_of_knotlab_label_and_avoid_the_benchmark_sets() -> None:
    from core.benchmark.tasks import EVAL_SEED, HOLDOUT_SEED, SET_SIZE, draw_seeds
    from core.learning.oracle import LABEL_SEED

    seeds = start_seeds(LABEL_SEED, 50)
    assert seeds == draw_seeds(LABEL_SEED, 50)  # execution i of `knotlab label --auto` starts from draw i
    assert len(seeds) == len(set(seeds)) == 50 and all(0 <= s < 2**32 for s in seeds)
    assert seeds[:10] == start_seeds(LABEL_SEED, 10)  # state i depends only on (seed, i)
    assert not set(seeds) & (set(draw_seeds(EVAL_SEED, SET_SIZE)) | set(draw_seeds(HOLDOUT_SEED, SET_SIZE)))
    assert set(start_seeds(LABEL_SEED + 1, 50)).isdisjoint(seeds)


@pytest.mark.slow  # ~1 min: the library, then two short searches each way
def test_auto_label_starts_where_knotlab_label_starts(make_client: ClientFactory, tiny_library_path: Path) -> None:
    """With the same seed, the job's executions start from the seeds and states `knotlab label --auto`
    (``core.learning.oracle.label_many``) starts from."""
    from core.benchmark.evaluate import EpisodeConfig
    from core.learning.oracle import OracleParams, label_many

    seed, n = 4242, 2
    cli = label_many(str(tiny_library_path), EpisodeConfig.for_task("overhand"), n=n, seed=seed,
                     params=OracleParams(n_candidates=1, max_simulations=1), n_workers=1)
    client = _app(make_client, tiny_library_path)
    job = _submit(client, "auto_label", task="overhand", n=n, seed=seed, labeler="oracle", n_candidates=1,
                  max_simulations=1, workers=1)
    done = wait_for_job(client, job["id"], FINISHED, timeout=300)
    assert done["status"] == "succeeded", (done["message"], done["error"])
    with client.app.state.session_factory() as session:
        executions = sorted(session.scalars(select(Execution).where(Execution.job_id == job["id"])),
                            key=lambda e: e.id)
        assert [e.seed for e in executions] == [r.seed for r in cli] == start_seeds(seed, n)
        for execution, result in zip(executions, cli, strict=True):
            run = result.run
            start = run.steps[0].state_l13 if run.steps else run.failure_states[0].state_l13
            assert np.array_equal(execution.initial_state, start)


@pytest.mark.slow  # ~2 min: builds the library (~40 s), labels, trains, evaluates one episode, labels guided
def test_auto_label_then_train_then_evaluate(make_client: ClientFactory, tiny_library_path: Path) -> None:
    client = _app(make_client, tiny_library_path)
    factory = client.app.state.session_factory
    t0 = time.monotonic()
    job = _submit(client, "auto_label", task="overhand", n=1, start="library", start_segment=SEGMENTS[1],
                  labeler="oracle", n_candidates=4, max_simulations=8, workers=1)
    done = wait_for_job(client, job["id"], FINISHED, timeout=300)
    assert done["status"] == "succeeded", (done["message"], done["error"])
    label_seconds = time.monotonic() - t0
    result = done["result"]
    assert result["complete"] == 1 and result["failed"] == 0 and len(result["execution_ids"]) == 1
    assert done["progress"] == 1.0 and done["message"] == "1/1 executions labelled, 1 reached the knot"
    with factory() as session:
        execution = session.get_one(Execution, result["execution_ids"][0])
        assert execution.source == ExecutionSource.ORACLE and execution.status == ExecutionStatus.COMPLETE
        assert execution.labeler.name == "oracle" and execution.job_id == job["id"]
        assert execution.knot_type == "overhand" and execution.library.path == str(tiny_library_path.resolve())
        steps = execution.steps
        committed = [s for s in steps if s.action is not None]
        # From seg01's start the recording is replayed until the overhand appears (after seg02).
        assert [s.action for s in committed] == SEGMENTS[1:3]
        assert [s.result_is_knot for s in committed] == [False, True]
        assert steps[-1].action is None and len(steps) == len(committed) + 1  # the knot state
        assert np.array_equal(execution.initial_state, steps[0].state)
        for step, after in zip(committed, steps[1:], strict=True):
            chosen = {c.segment_name: c for c in step.candidates}[step.action]
            assert chosen.sim_status == "done" and chosen.failure_cause is None
            assert np.array_equal(chosen.outcome_state, after.state)
            assert step.cloud_xyz.shape[1] == 3 and step.committed_at is not None
        assert committed[-1].candidates[0].knot_type == "overhand"
        tied = {c.segment_name: c for c in committed[-1].candidates}[committed[-1].action]
        assert tied.pull_verdict is not None and tied.pull_verdict["passed"] is True  # the pull test's, stored
        assert session.scalar(select(func.count()).select_from(FailureState)) == result["failure_states"]

    t1 = time.monotonic()
    train = _submit(client, "train", task="overhand")
    done = wait_for_job(client, train["id"], FINISHED, timeout=300)
    assert done["status"] == "succeeded", (done["message"], done["error"])
    train_seconds = time.monotonic() - t1
    result = done["result"]
    assert result["n_executions"] == 1 and result["n_states"] == 2 and result["fit"]["status"] == "optimal"
    with factory() as session:
        model = session.get_one(TrainedModel, result["model_id"])
        assert model.task == "overhand" and model.feature_set == "bias_cost" and (model.C, model.D) == (100.0, 1.0)
        assert model.label_snapshot["execution_ids"] == [execution.id] and model.job_id == train["id"]
        assert model.n_labelled_steps == 2 and model.library_id == execution.library_id
        qmodel = model.parameters["qmodel"]
        assert np.allclose(qmodel["weights_m"], model.weights) and qmodel["provenance"]["features"]
    # Only human labels: there are none.
    human = wait_for_job(client, _submit(client, "train", task="overhand", source="human")["id"], FINISHED, timeout=60)
    assert human["status"] == "failed" and "no complete human-labelled overhand executions" in human["message"]

    t2 = time.monotonic()
    evaluate = _submit(client, "evaluate", task="overhand", model_from_job_id=train["id"], states="seed:5", n=1,
                       workers=1)
    done = wait_for_job(client, evaluate["id"], FINISHED, timeout=600)
    assert done["status"] == "succeeded", (done["message"], done["error"])
    evaluate_seconds = time.monotonic() - t2
    result = done["result"]
    with factory() as session:
        run = session.get_one(EvaluationRun, result["evaluation_id"])
        assert run.policy == "reactive" and run.model_id == model.id and run.state_set == "seed:5"
        assert run.n_episodes == 1 and run.job_id == evaluate["id"]
        assert run.success_rate == result["success_rate"] == run.n_success
        assert [run.wilson_low, run.wilson_high] == result["interval"] and run.wilson_low < run.wilson_high
        (episode,) = session.scalars(select(EvaluationEpisode).where(EvaluationEpisode.run_id == run.id)).all()
        assert episode.index == 0 and 1 <= episode.n_actions <= 5 and episode.wall_time_seconds > 0
        assert episode.success == (episode.failure_cause is None)
        assert len(result["episode_actions"]["0"]) == episode.n_actions
        assert session.scalar(select(func.count()).select_from(Step)) == 3  # evaluation writes no labels
    # The oracle guided by that model (candidates in its Q order) labels the same start.
    guided = _submit(client, "auto_label", task="overhand", n=1, start="library", start_segment=SEGMENTS[1],
                     labeler="oracle", n_candidates=4, max_simulations=8, workers=1, guide_model_id=model.id)
    done = wait_for_job(client, guided["id"], FINISHED, timeout=300)
    assert done["status"] == "succeeded" and done["result"]["complete"] == 1, (done["message"], done["error"])
    assert done["result"]["guide_model_id"] == model.id
    # The search teacher with that model as its lookahead's value labels lookahead's path from it.
    search = _submit(client, "auto_label", task="overhand", n=1, start="library", start_segment=SEGMENTS[1],
                     labeler="search", guide_model_id=model.id, width=1, depth=1, workers=1)
    done = wait_for_job(client, search["id"], FINISHED, timeout=300)
    assert done["status"] == "succeeded" and done["result"]["complete"] == 1, (done["message"], done["error"])
    with factory() as session:
        execution = session.get_one(Execution, done["result"]["execution_ids"][0])
        assert [s.action for s in execution.steps if s.action is not None] == [SEGMENTS[1], SEGMENTS[2]]
    print(f"auto_label {label_seconds:.0f} s, train {train_seconds:.0f} s, evaluate {evaluate_seconds:.0f} s")


@pytest.mark.slow  # ~1 min: the library, then the expert's 2 x 2 candidates and rollouts
def test_auto_label_with_the_expert_keeps_its_verdicts(make_client: ClientFactory, tiny_library_path: Path) -> None:
    client = _app(make_client, tiny_library_path)
    job = _submit(client, "auto_label", task="overhand", n=1, start="library", start_segment=SEGMENTS[1],
                  n_candidates=2, rollouts=1, rounds=0, workers=1)
    done = wait_for_job(client, job["id"], FINISHED, timeout=300)
    assert done["status"] == "succeeded", (done["message"], done["error"])
    assert done["result"]["complete"] == 1, done["result"]
    with client.app.state.session_factory() as session:
        execution = session.get_one(Execution, done["result"]["execution_ids"][0])
        committed = [s for s in execution.steps if s.action is not None]
        assert [s.action for s in committed] == [SEGMENTS[1], SEGMENTS[2]]
        # every candidate judged up to the first that ties (the label), each with its verdict
        assert all(1 <= len(s.candidates) <= 2 and all(c.knot_type for c in s.candidates) for s in committed)
        tied = committed[-1].candidates[-1]
        assert tied.segment_name == committed[-1].action and tied.pull_verdict["passed"] is True


@pytest.mark.slow  # ~40 s, mostly the library and spawned processes starting
def test_cancel_evaluate_in_a_process_pool(make_client: ClientFactory, tiny_library_path: Path) -> None:
    client = _app(make_client, tiny_library_path)
    job = _submit(client, "evaluate", task="overhand", policy="nn", states="seed:7", n=2, workers=2)
    deadline = time.monotonic() + 300
    while True:  # wait until the episodes run in the pool
        current = client.get(f"/api/jobs/{job['id']}").json()
        if (current["message"] or "").startswith("nn on 2 seed:7 states (2 processes)"):
            break
        assert current["status"] not in FINISHED and time.monotonic() < deadline, current
        time.sleep(0.2)
    time.sleep(2.0)  # the pool's processes have started
    start = time.monotonic()
    assert client.post(f"/api/jobs/{job['id']}/cancel", headers={"X-Knotlab-Labeler": "alice"}).status_code == 200
    done = wait_for_job(client, job["id"], FINISHED, timeout=30)
    assert done["status"] == "cancelled" and done["message"] == "cancelled", done
    assert time.monotonic() - start < 8  # cooperatively, well before the 10 s grace period
    with client.app.state.session_factory() as session:
        assert session.scalar(select(func.count()).select_from(EvaluationRun)) == 0


pytestmark = pytest.mark.timeout(900)
