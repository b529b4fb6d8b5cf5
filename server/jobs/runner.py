"""The body of a job's process: load the job, run its kind, record the outcome.

Runs in a fresh *spawned* process (no state inherited from the server), with its own engine.
It exits as soon as the server process dies (so a SIGKILLed server leaves no orphan that keeps
writing), and it ignores Ctrl-C (the server decides when its jobs stop).
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import signal
import threading
import traceback
from collections.abc import Sequence

from db.models import Job, JobStatus
from db.session import create_db_engine, create_session_factory
from server.jobs.progress import JobCancelled, JobLost, ProgressReporter
from server.jobs.registry import get_job_kind, import_job_modules
from server.jobs.service import finish_job

log = logging.getLogger(__name__)

EXIT_PARENT_DIED = 70
MAX_ERROR_CHARS = 20_000


def _exit_when_parent_dies() -> None:
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()  # returns when the parent's end of the pipe closes, i.e. the parent is gone
        os._exit(EXIT_PARENT_DIED)

    threading.Thread(target=watch, name="knotlab-parent-watch", daemon=True).start()


def run_job_process(database_url: str, job_id: int, modules: Sequence[str], progress_seconds: float) -> None:
    """Process entry point (must stay a module-level function: it is pickled for spawn)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_when_parent_dies()
    engine = create_db_engine(database_url)
    factory = create_session_factory(engine)
    reporter = ProgressReporter(factory, job_id, min_interval=progress_seconds)
    try:
        try:
            import_job_modules(modules)
            with factory() as session:
                job = session.get_one(Job, job_id)
                kind, params = get_job_kind(job.kind), dict(job.params)
            result = kind.func(params, reporter)
            if not isinstance(result, dict):
                raise TypeError(f"job kind {kind.name!r} returned {type(result).__name__}, expected a dict")
            json.dumps(result)  # fail here, with the job's name on it, rather than in the UPDATE
        except JobLost:
            log.warning("job %d is no longer ours; stopping without a result", job_id)
            return
        except JobCancelled:
            with factory() as session:
                finish_job(session, job_id, JobStatus.CANCELLED, message="cancelled")
                session.commit()
            return
        except Exception as error:
            text = traceback.format_exc()[-MAX_ERROR_CHARS:]
            with factory() as session:
                finish_job(
                    session,
                    job_id,
                    JobStatus.FAILED,
                    error=text,
                    message=f"failed: {type(error).__name__}: {error}"[:2000],
                )
                session.commit()
            return
        with factory() as session:
            finish_job(
                session,
                job_id,
                JobStatus.SUCCEEDED,
                result=result,
                progress=1.0,
                message=reporter.message or "done",
            )
            session.commit()
    finally:
        engine.dispose()
