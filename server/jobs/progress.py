"""How a running job reports progress and learns that it was cancelled.

The reporter lives in the job's process and writes to the job's row directly (throttled to one
write per ``min_interval`` seconds, so a tight loop may call it freely). Each write also reads
``cancel_requested``: a cancelled job gets ``JobCancelled`` raised from its next write. Let it
propagate (clean up in ``finally``); the runner records the job as cancelled.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from db.base import utcnow
from db.models import Job, JobStatus
from db.session import execute_update

MAX_MESSAGE_CHARS = 2000


class JobCancelled(Exception):
    """Raised inside a job when its cancellation was requested."""


class JobLost(JobCancelled):
    """Raised when the job's row is no longer running under this process (e.g. a restarted server
    marked it interrupted): the process must stop without writing a result."""


class ProgressReporter:
    """``progress(fraction, message)``: fraction in [0, 1] (None keeps the last), message optional.

    It is also the job's handle on its context: ``job_id`` (e.g. to link rows the job writes,
    such as ``TrainedModel.job_id``) and ``session_factory`` (the job process's own database
    sessions; commit what the job produces in its own transactions).
    """

    def __init__(
        self,
        session_factory: sessionmaker[Session],
        job_id: int,
        *,
        min_interval: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.session_factory = session_factory
        self.job_id = job_id
        self.min_interval = min_interval
        self._clock = clock
        self._last_write = -math.inf
        self._dirty = False
        self.fraction = 0.0
        self.message: str | None = None

    def __call__(self, fraction: float | None = None, message: str | None = None, *, force: bool = False) -> None:
        if fraction is not None:
            if not (isinstance(fraction, int | float) and 0.0 <= fraction <= 1.0):
                raise ValueError(f"progress fraction must be a number in [0, 1], got {fraction!r}")
            self.fraction = float(fraction)
            self._dirty = True
        if message is not None:
            self.message = message[:MAX_MESSAGE_CHARS]
            self._dirty = True
        if force or self._clock() - self._last_write >= self.min_interval:
            self._write()

    def check_cancelled(self) -> None:
        """Raise ``JobCancelled`` if cancellation was requested (reads the DB at most once per
        ``min_interval``); for long loops that have no progress to report."""
        self()

    def flush(self) -> None:
        """Write pending progress now (the runner does this before recording the result)."""
        if self._dirty:
            self._write()

    def _write(self) -> None:
        self._last_write = self._clock()
        with self.session_factory() as session:
            values: dict[str, Any] = {"updated_at": utcnow()}
            if self._dirty:
                values |= {"progress": self.fraction, "message": self.message}
            updated = execute_update(
                session, update(Job).where(Job.id == self.job_id, Job.status == JobStatus.RUNNING).values(**values)
            )
            cancel_requested = session.scalar(select(Job.cancel_requested).where(Job.id == self.job_id))
            session.commit()
        self._dirty = False
        if updated != 1:
            raise JobLost(f"job {self.job_id} is no longer running in this process")
        if cancel_requested:
            raise JobCancelled(f"job {self.job_id} was cancelled")
