"""The job-kind registry and the progress reporter, without processes."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import BaseModel, ValidationError
from sqlalchemy.orm import Session, sessionmaker

from db.migrate import upgrade_to_head
from db.models import Job, JobStatus
from db.session import create_db_engine, create_session_factory
from server.jobs import JobCancelled, ProgressReporter, get_job_kind, register_job_kind
from server.jobs.progress import JobLost
from server.jobs.registry import UnknownJobKind
from tests.server import job_kinds


class P(BaseModel):
    x: int = 1


def test_register_rules() -> None:
    assert register_job_kind("test_sum", job_kinds.sum_numbers, job_kinds.SumParams).name == "test_sum"  # again: ok
    with pytest.raises(ValueError, match="already registered by tests.server.job_kinds.sum_numbers"):
        register_job_kind("test_sum", job_kinds.sleep_silently, P)

    def local(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
        return {}

    with pytest.raises(ValueError, match="module level"):
        register_job_kind("test_local", local, P)
    with pytest.raises(ValueError, match="job kind names"):
        register_job_kind("bad name!", job_kinds.sum_numbers, P)
    with pytest.raises(TypeError, match="BaseModel subclass"):
        register_job_kind("test_x", job_kinds.sum_numbers, dict)  # type: ignore[arg-type]
    with pytest.raises(UnknownJobKind, match="unknown job kind 'nope'"):
        get_job_kind("nope")
    kind = get_job_kind("test_sum")
    assert kind.validate_params({"numbers": [1]}) == {"numbers": [1.0], "step_seconds": 0.0, "fail_at": None}
    with pytest.raises(ValidationError):
        kind.validate_params({"numbers": "many"})


@pytest.fixture
def factory(tmp_path) -> sessionmaker[Session]:  # noqa: ANN001
    url = f"sqlite:///{tmp_path / 'p.db'}"
    upgrade_to_head(url)
    return create_session_factory(create_db_engine(url))


def _running_job(factory: sessionmaker[Session]) -> int:
    with factory() as session:
        job = Job(kind="test_sum", params={}, status=JobStatus.RUNNING)
        session.add(job)
        session.commit()
        return job.id


def test_progress_is_throttled_and_reports_cancellation(factory: sessionmaker[Session]) -> None:
    job_id = _running_job(factory)
    now = [0.0]
    progress = ProgressReporter(factory, job_id, min_interval=1.0, clock=lambda: now[0])
    progress(0.1, "first")  # written (first call)
    progress(0.2, "second")  # throttled
    with factory() as session:
        job = session.get_one(Job, job_id)
        assert (job.progress, job.message) == (0.1, "first")
    now[0] = 1.5
    progress(0.3)
    with factory() as session:
        job = session.get_one(Job, job_id)
        assert (job.progress, job.message) == (0.3, "second")
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        progress(1.5)
    with factory() as session:
        session.get_one(Job, job_id).cancel_requested = True
        session.commit()
    progress(0.4)  # throttled: does not look yet
    now[0] = 3.0
    with pytest.raises(JobCancelled):
        progress.check_cancelled()
    with factory() as session:
        session.get_one(Job, job_id).status = JobStatus.INTERRUPTED
        session.commit()
    with pytest.raises(JobLost):
        progress(0.5, force=True)
