"""The executor a job process runs its simulations on (``core.parallel``): the kind and Ray address of
``KNOTLAB_EXECUTOR`` / ``KNOTLAB_RAY_ADDRESS`` (``server.settings.executor_from_env``; job processes
get no settings object), with the job's ``workers``. One worker runs in the job's own process, where
``Transition`` checks for cancellation before every action (``core.parallel.executor.checkpoint``);
more run in spawned processes or on Ray, which the job's cancellation check stops at once."""

from __future__ import annotations

from core.parallel.executor import Executor, ExecutorUnavailable, default_workers, make_executor
from server.jobs.common import JobError


def job_workers(requested: int | None, n_items: int) -> int | None:
    """How many workers a job of ``n_items`` uses: ``requested``, else all cores (local) or the
    cluster's CPUs (ray: None), never more than the items."""
    from server.settings import executor_from_env

    kind, _ = executor_from_env()
    if requested is None and kind == "ray":
        return None
    return max(1, min(requested or default_workers(), n_items))


def job_executor(workers: int | None) -> Executor:
    from server.settings import executor_from_env

    kind, address = executor_from_env()
    try:
        return make_executor(kind=kind, workers=workers, ray_address=address)
    except ExecutorUnavailable as error:
        raise JobError(str(error)) from None


__all__ = ["job_executor", "job_workers"]
