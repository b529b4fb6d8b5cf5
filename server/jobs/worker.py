"""The job worker: one thread in the server that claims queued jobs and runs each in its own
spawned process, so CPU-heavy jobs never block the API and a dying server cannot leave a
half-written job (the database is the only shared state; every write is a transaction).

The thread wakes every ``poll_seconds`` (or at once on ``wake()``), reaps finished processes,
enforces cancellations (a cancelled job that has not stopped by itself within
``cancel_grace_seconds`` is killed) and starts queued jobs up to ``concurrency``.
"""

from __future__ import annotations

import logging
import multiprocessing
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.process import BaseProcess

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from db.models import Job, JobStatus
from server.jobs.runner import run_job_process
from server.jobs.service import INTERRUPTED_MESSAGE, claim_next_job, finish_job

log = logging.getLogger(__name__)

_SPAWN = multiprocessing.get_context("spawn")


@dataclass
class _Running:
    process: BaseProcess
    cancel_seen_at: float | None = None
    killed_for_cancel: bool = False


class JobWorker:
    def __init__(
        self,
        *,
        session_factory: sessionmaker[Session],
        database_url: str,
        modules: Sequence[str],
        concurrency: int = 1,
        poll_seconds: float = 0.5,
        progress_seconds: float = 0.5,
        cancel_grace_seconds: float = 10.0,
    ) -> None:
        self._session_factory = session_factory
        self._database_url = database_url
        self._modules = tuple(modules)
        self._concurrency = concurrency
        self._poll_seconds = poll_seconds
        self._progress_seconds = progress_seconds
        self._cancel_grace_seconds = cancel_grace_seconds
        self._running: dict[int, _Running] = {}
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def is_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def running_job_ids(self) -> list[int]:
        return list(self._running)

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("the job worker was already started")
        self._thread = threading.Thread(target=self._loop, name="knotlab-job-worker", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        """Look for work now (called after a job was enqueued or cancelled)."""
        self._wake.set()

    def stop(self, *, timeout: float = 10.0) -> None:
        """Stop claiming, stop the running job processes and mark their jobs interrupted."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        for job_id, running in list(self._running.items()):
            process = running.process
            if process.is_alive():
                process.terminate()
                process.join(5.0)
                if process.is_alive():
                    process.kill()
                    process.join(5.0)
            with self._session_factory() as session:
                finish_job(session, job_id, JobStatus.INTERRUPTED, message=INTERRUPTED_MESSAGE)
                session.commit()
            del self._running[job_id]

    def _loop(self) -> None:
        while not self._stopping.is_set():
            self._wake.clear()  # before the work: a wake() during it triggers another round at once
            try:
                self._reap()
                self._enforce_cancellations()
                self._start_queued()
            except Exception:  # a database hiccup must not kill the worker for good
                log.exception("job worker iteration failed; retrying")
            self._wake.wait(self._poll_seconds)

    def _start_queued(self) -> None:
        while len(self._running) < self._concurrency and not self._stopping.is_set():
            with self._session_factory() as session:
                job = claim_next_job(session)
                session.commit()
            if job is None:
                return
            process = _SPAWN.Process(
                target=run_job_process,
                args=(self._database_url, job.id, self._modules, self._progress_seconds),
                name=f"knotlab-job-{job.id}",
            )
            try:
                process.start()
            except Exception as error:
                with self._session_factory() as session:
                    finish_job(session, job.id, JobStatus.FAILED, error=f"could not start the job process: {error}")
                    session.commit()
                raise
            self._running[job.id] = _Running(process=process)
            with self._session_factory() as session:
                session.execute(update(Job).where(Job.id == job.id).values(worker_pid=process.pid))
                session.commit()
            log.info("job %d (%s) started in process %s", job.id, job.kind, process.pid)

    def _reap(self) -> None:
        for job_id, running in list(self._running.items()):
            process = running.process
            if process.is_alive():
                continue
            process.join()
            code = process.exitcode
            with self._session_factory() as session:
                if running.killed_for_cancel:
                    finish_job(
                        session,
                        job_id,
                        JobStatus.CANCELLED,
                        message=f"cancelled: stopped after {self._cancel_grace_seconds:g} s without responding",
                    )
                else:
                    # A no-op when the process recorded its own end, which it does unless it died.
                    if code is not None and code < 0:
                        how = f"was killed by signal {-code}"
                    else:
                        how = f"exited with code {code}"
                    finish_job(
                        session,
                        job_id,
                        JobStatus.FAILED,
                        error=f"the job process {how} before recording a result",
                        message=f"failed: job process {how}",
                    )
                session.commit()
            process.close()
            del self._running[job_id]
            log.info("job %d process ended (exit code %s)", job_id, code)

    def _enforce_cancellations(self) -> None:
        if not self._running:
            return
        with self._session_factory() as session:
            cancelled = set(
                session.scalars(select(Job.id).where(Job.id.in_(list(self._running)), Job.cancel_requested.is_(True)))
            )
        now = time.monotonic()
        for job_id in cancelled:
            running = self._running[job_id]
            if running.cancel_seen_at is None:
                running.cancel_seen_at = now
            elif now - running.cancel_seen_at >= self._cancel_grace_seconds and not running.killed_for_cancel:
                waited = now - running.cancel_seen_at
                log.warning("job %d ignored its cancellation for %.0f s: killing it", job_id, waited)
                running.killed_for_cancel = True
                running.process.kill()
