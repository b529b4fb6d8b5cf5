"""Background jobs: persisted in the ``jobs`` table, run by ``JobWorker`` in spawned processes; the
learning kinds (``kinds``) simulate on the ``core.parallel`` executor of ``executor`` (``KNOTLAB_EXECUTOR``).

Public API for code that provides job kinds: ``register_job_kind``, ``ProgressReporter``,
``JobCancelled`` (this package imports no web framework, so job processes start light).
"""

from server.jobs.progress import JobCancelled, ProgressReporter
from server.jobs.registry import JobKind, get_job_kind, register_job_kind, registered_job_kinds

__all__ = ["JobCancelled", "JobKind", "ProgressReporter", "get_job_kind", "register_job_kind", "registered_job_kinds"]
