"""Model round trips, SQLite pragmas, constraints, cascades and the execution version counter."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from sqlalchemy import Engine, func, select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.orm.exc import StaleDataError

from db.arrays import arrays_equal
from db.models import (
    Candidate,
    CandidateStatus,
    EvaluationEpisode,
    EvaluationRun,
    Execution,
    ExecutionStatus,
    FailureState,
    Job,
    JobStatus,
    Labeler,
    Step,
    TrainedModel,
)
from db.session import session_scope
from tests.db.sample_data import populate


def test_sqlite_pragmas(engine: Engine) -> None:
    with engine.connect() as connection:
        assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert connection.execute(text("PRAGMA busy_timeout")).scalar() == 30000


def test_labelled_execution_round_trip(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        ids = populate(session)
        expected = {
            e.id: [(s.index, s.state.copy(), s.cloud_xyz.copy(), s.action) for s in e.steps]
            for e in session.scalars(select(Execution))
        }
    with session_factory() as session:
        execution = session.get_one(Execution, ids.executions[0])
        assert execution.status is ExecutionStatus.COMPLETE
        assert execution.labeler is not None and execution.labeler.name == "alice"
        assert execution.library is not None and execution.library.segment_names[0] == "demo0-seg00"
        assert execution.version == 1
        assert execution.created_at.tzinfo is dt.UTC
        for step, (index, state, cloud, action) in zip(execution.steps, expected[execution.id], strict=True):
            assert step.index == index and step.action == action
            assert arrays_equal(step.state, state) and arrays_equal(step.cloud_xyz, cloud)
            assert [c.rank for c in step.candidates] == [0, 1, 2, 3]
            costs = [c.registration_cost for c in step.candidates]
            assert costs == sorted(costs)
            assert step.candidates[0].sim_status is CandidateStatus.DONE
            assert step.candidates[0].cost_components is not None
        assert execution.steps[-1].result_is_knot is True
        assert execution.steps[-1].committed_at == dt.datetime(2025, 1, 1, 12, 2, tzinfo=dt.UTC)
        failure = session.get_one(FailureState, ids.failures[0])
        assert failure.step is not None and failure.step.index == 2


def test_naive_datetimes_are_refused(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        session.add(Labeler(name="carol", created_at=dt.datetime(2025, 1, 1)))
        with pytest.raises(Exception, match="timezone-aware"):
            session.commit()


def test_candidate_replay_arrays_and_outcome(session_factory: sessionmaker[Session]) -> None:
    rng = np.random.default_rng(1)
    replay_rope = rng.normal(size=(120, 50, 3)).astype(np.float32)
    replay_grippers = np.tile(np.eye(4), (120, 2, 1, 1))
    with session_factory() as session:
        ids = populate(session)
        step = session.get_one(Execution, ids.executions[1]).steps[2]
        candidate = step.candidates[3]
        candidate.replay_rope = replay_rope
        candidate.replay_grippers = replay_grippers
        candidate.outcome_state = rng.normal(size=(50, 13))
        candidate.sim_status = CandidateStatus.DONE
        session.commit()
        candidate_id = candidate.id
    with session_factory() as session:
        candidate = session.get_one(Candidate, candidate_id)
        assert arrays_equal(candidate.replay_rope, replay_rope)
        assert arrays_equal(candidate.replay_grippers, replay_grippers)
        assert candidate.outcome_state is not None and candidate.outcome_state.shape == (50, 13)


def test_unique_step_index_per_execution(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        ids = populate(session)
        session.add(Step(execution_id=ids.executions[0], index=0, state=np.zeros(3), cloud_xyz=np.zeros((1, 3))))
        with pytest.raises(IntegrityError, match="UNIQUE"):
            session.commit()


def test_foreign_keys_are_enforced(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        session.add(Step(execution_id=999, index=0, state=np.zeros(3), cloud_xyz=np.zeros((1, 3))))
        with pytest.raises(IntegrityError, match="FOREIGN KEY"):
            session.commit()


def test_labelers_with_labels_cannot_be_deleted(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        ids = populate(session)
        with pytest.raises(IntegrityError, match="FOREIGN KEY"):
            session.execute(text("DELETE FROM labelers WHERE id = :id"), {"id": ids.labelers["alice"]})


def test_deleting_an_execution_cascades_but_keeps_failure_labels(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        ids = populate(session)
        n_candidates = session.scalar(select(func.count()).select_from(Candidate))
        session.delete(session.get_one(Execution, ids.executions[1]))
        session.commit()
    with session_factory() as session:
        assert session.scalar(select(func.count()).select_from(Step).where(Step.execution_id == ids.executions[1])) == 0
        assert session.scalar(select(func.count()).select_from(Candidate)) == n_candidates - 3 * 4
        failure = session.get_one(FailureState, ids.failures[0])
        assert failure.execution_id is None and failure.step_id is None
        assert failure.state.shape == (50, 13)


def test_concurrent_execution_updates_one_wins(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        execution_id = populate(session).executions[1]
    first, second = session_factory(), session_factory()
    try:
        a = first.get_one(Execution, execution_id)
        b = second.get_one(Execution, execution_id)
        assert a.version == b.version == 1
        a.status = ExecutionStatus.COMPLETE
        first.commit()
        b.status = ExecutionStatus.ABANDONED
        with pytest.raises(StaleDataError):
            second.commit()
    finally:
        first.close()
        second.close()
    with session_factory() as session:
        execution = session.get_one(Execution, execution_id)
        assert execution.status is ExecutionStatus.COMPLETE and execution.version == 2


def test_session_scope_rolls_back_on_error(session_factory: sessionmaker[Session]) -> None:
    with pytest.raises(RuntimeError), session_scope(session_factory) as session:
        session.add(Labeler(name="carol"))
        session.flush()
        raise RuntimeError("boom")
    with session_factory() as session:
        assert session.scalar(select(func.count()).select_from(Labeler)) == 0


def test_jobs_models_and_evaluations_round_trip(session_factory: sessionmaker[Session]) -> None:
    with session_factory() as session:
        job = Job(kind="train", params={"task": "overhand", "C": 100.0})
        session.add(job)
        session.flush()
        model = TrainedModel(
            task="overhand",
            feature_set="bias+regcost+ee",
            C=100.0,
            D=1.0,
            weights=np.linspace(-1, 1, 151),
            parameters={"margin": "gripper"},
            label_snapshot={"execution_ids": [1, 2]},
            n_labelled_steps=6,
            job_id=job.id,
            provenance={"git": "abc123"},
        )
        run = EvaluationRun(
            policy="reactive",
            task="overhand",
            state_set="evaluation",
            model=model,
            n_episodes=2,
            n_success=1,
            success_rate=0.5,
            wilson_low=0.09,
            wilson_high=0.91,
            mean_actions=3.5,
            wall_time_seconds=12.0,
            job_id=job.id,
        )
        run.episodes = [
            EvaluationEpisode(index=0, success=True, n_actions=3, knot_type="trefoil", wall_time_seconds=5.0),
            EvaluationEpisode(index=1, success=False, n_actions=5, failure_cause="step limit"),
        ]
        session.add(run)
        session.commit()
        run_id, job_id = run.id, job.id
    with session_factory() as session:
        run = session.get_one(EvaluationRun, run_id)
        assert [e.success for e in run.episodes] == [True, False]
        assert run.model is not None and arrays_equal(run.model.weights, np.linspace(-1, 1, 151))
        job = session.get_one(Job, job_id)
        assert job.status is JobStatus.QUEUED and job.progress == 0.0 and job.cancel_requested is False
        assert job.params == {"task": "overhand", "C": 100.0}
