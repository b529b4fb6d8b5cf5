"""Automatic retraining: train + evaluate enqueued once per N completed executions of a task."""

from __future__ import annotations

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import select

from db.models import ExecutionStatus, Job, Labeler, Library
from server.jobs.retrain import on_execution_completed
from tests.db.sample_data import add_execution, populate
from tests.server.conftest import wait_for_job

KINDS = {"train_kind": "test_train", "evaluate_kind": "test_evaluate"}


def _complete_one(client: TestClient, task: str = "overhand") -> None:
    with client.app.state.session_factory() as session:
        labeler = session.scalars(select(Labeler)).first()
        library = session.scalars(select(Library)).first()
        add_execution(
            session,
            np.random.default_rng(),
            task=task,
            labeler=labeler,
            library=library,
            n_steps=1,
            status=ExecutionStatus.COMPLETE,
            seed=0,
        )
        session.commit()


def test_milestones_enqueue_train_then_evaluate_once(client: TestClient) -> None:
    factory = client.app.state.session_factory
    with factory() as session:
        populate(session)  # one complete overhand execution
    assert on_execution_completed(factory, task="overhand", every_n=0, **KINDS) == []  # off
    assert on_execution_completed(factory, task="overhand", every_n=2, **KINDS) == []  # 1 complete
    _complete_one(client)  # 2 complete
    train_id, evaluate_id = on_execution_completed(factory, task="overhand", every_n=2, **KINDS)
    assert on_execution_completed(factory, task="overhand", every_n=2, **KINDS) == []  # same milestone
    _complete_one(client)  # 3
    assert on_execution_completed(factory, task="overhand", every_n=2, **KINDS) == []
    _complete_one(client, task="figure_eight")  # other task: 2 figure-eight
    assert len(on_execution_completed(factory, task="figure_eight", every_n=2, **KINDS)) == 2
    _complete_one(client)  # 4 overhand
    assert len(on_execution_completed(factory, task="overhand", every_n=2, **KINDS)) == 2

    with factory() as session:
        train, evaluate = session.get_one(Job, train_id), session.get_one(Job, evaluate_id)
        assert train.trigger == "retrain:overhand:2:test_train" and train.params["task"] == "overhand"
        assert evaluate.after_job_id == train_id and evaluate.params["model_from_job_id"] == train_id
        assert train.created_by is None
    done = wait_for_job(client, evaluate_id, {"succeeded", "failed", "cancelled"})
    assert done["status"] == "succeeded", done
    assert done["result"]["evaluated_model"] == 1000 + train_id


def test_unregistered_kinds_enqueue_nothing(client: TestClient) -> None:
    factory = client.app.state.session_factory
    with factory() as session:
        populate(session)
    # Kinds that are not registered: the hook stays quiet instead of queueing jobs nobody can run.
    assert on_execution_completed(factory, task="overhand", every_n=1, train_kind="no_such_train",
                                  evaluate_kind="no_such_evaluate") == []
    with factory() as session:
        assert session.scalars(select(Job)).all() == []
