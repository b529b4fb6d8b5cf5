"""``RayExecutor``: work on a Ray cluster, or on a local Ray this process starts (``core.parallel.executor``).

Ray is an optional extra (``pip install -e '.[ray]'``), imported only when this executor is made.

- A map with a setup runs on one *actor* per worker (``_Host``): the actor builds the state once
  (library, registrar, policy) and runs that map's items one at a time; at most ``workers`` items
  run. Actors live for one map.
- ``submit`` and maps without a setup are Ray tasks (one CPU each).
- A dead worker process (killed, crashed): Ray restarts the actor once (which builds its state
  again) and re-runs the task it was running once (``max_restarts=1``, ``max_task_retries=1``;
  tasks: ``max_retries=1``); a second death fails the map with ``WorkerDied``. Finished results
  are already in this process.
- Stopping (a failed ``check``, an error, an abandoned iteration): the map's actors are killed
  (``ray.kill``) and its tasks force-cancelled, so cancelled work does not go on on the cluster.

``address``: None starts a local Ray (``workers`` CPUs, default all of this machine's); otherwise
``ray.init(address=...)`` joins a running cluster ("auto", "HOST:6379", "ray://HOST:10001"). A Ray
this executor started is shut down by ``close``; one that was running before is left alone.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from core.parallel.executor import (
    CHECK_SECONDS,
    RAY_INSTALL_HINT,
    Check,
    ExecutorUnavailable,
    Order,
    WorkerDied,
    WorkerSetup,
    call_task,
    close_state,
    in_input_order,
)


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ExecutorUnavailable(f"the ray executor needs Ray, which is not installed: {RAY_INSTALL_HINT}") from None
    return ray


class _Host:
    """One worker of a map (made a Ray actor class by ``_remote_classes``)."""

    def __init__(self, setup: WorkerSetup | None) -> None:
        from core.parallel.worker_guard import exit_with_parent

        exit_with_parent()  # a local Ray's worker outlives nothing it does not have to
        self.state = setup.build() if setup is not None else None

    def run(self, fn: Callable[..., Any], args: tuple[Any, ...], with_state: bool) -> Any:
        return call_task(self.state, fn, args, with_state)

    def pid(self) -> int:
        return os.getpid()

    def close(self) -> None:
        close_state(self.state)


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(*args)


class _RayFuture(cf.Future[Any]):
    """A future of a Ray task; ``cancel()`` also cancels the task (until it has finished)."""

    def __init__(self, ray: Any, ref: Any) -> None:
        super().__init__()
        self._ray, self._ref = ray, ref
        # Ray resolves the task's own future (with TaskCancelledError on a cancel) on another thread:
        # copying that and cancelling this one must not interleave (a CANCELLED future still accepts a
        # result in concurrent.futures, and would then no longer say it was cancelled).
        self._copy_lock = threading.RLock()  # (a done callback may cancel its own future)
        ref.future().add_done_callback(self._copy)

    def _copy(self, done: cf.Future[Any]) -> None:
        with self._copy_lock:
            if self.cancelled():
                return
            error = done.exception()
            if error is not None:
                self.set_exception(error)
            else:
                self.set_result(done.result())

    def cancel(self) -> bool:
        with self._copy_lock:
            if not super().cancel():  # finished (or copied) already
                return False
        self._ray.cancel(self._ref, force=True)
        return True


class RayExecutor:
    """See the module docstring."""

    def __init__(self, *, workers: int | None = None, address: str | None = None) -> None:
        ray = import_ray()
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            if address is None:
                ray.init(num_cpus=workers, include_dashboard=False, configure_logging=False)
            else:
                ray.init(address=address, configure_logging=False)
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._host = ray.remote(num_cpus=1, max_restarts=1, max_task_retries=1)(_Host)
        self._task = ray.remote(num_cpus=1, max_retries=1)(_call)
        self._lock = threading.Lock()
        self._submitted: set[_RayFuture] = set()  # not finished yet: cancelled by close

    # -- the interface ----------------------------------------------------------------------------

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> cf.Future[Any]:
        future = _RayFuture(self._ray, self._task.remote(fn, args))
        with self._lock:
            self._submitted.add(future)
        future.add_done_callback(self._forget)
        return future

    def _forget(self, future: cf.Future[Any]) -> None:
        with self._lock:
            self._submitted.discard(future)

    def map(self, fn: Callable[..., Any], items: Iterable[Any], *, setup: WorkerSetup | None = None,
            check: Check | None = None, order: Order = "completion") -> Iterator[tuple[int, Any]]:
        pairs = self._map(fn, list(items), setup, check)
        return in_input_order(pairs) if order == "input" else pairs

    def close(self) -> None:
        """Cancel unfinished submissions (on a cluster too); shut down a Ray this executor started."""
        with self._lock:
            unfinished, self._submitted = list(self._submitted), set()
        for future in unfinished:
            future.cancel()
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- maps -------------------------------------------------------------------------------------

    def _map(self, fn: Callable[..., Any], items: list[Any], setup: WorkerSetup | None,
             check: Check | None) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        n_hosts = min(self.workers, len(items))
        hosts = [self._host.remote(setup) for _ in range(n_hosts)] if setup is not None else []
        idle = list(hosts)
        slots = n_hosts
        running: dict[Any, tuple[int, Any]] = {}  # ref -> (k, host or None)
        todo = iter(enumerate(items))
        finished = False
        try:
            while True:
                while len(running) < slots and (job := next(todo, None)) is not None:
                    k, item = job
                    if setup is not None:
                        host = idle.pop()
                        running[host.run.remote(fn, (item,), True)] = (k, host)
                    else:
                        running[self._task.remote(fn, (item,))] = (k, None)
                if not running:
                    break
                done, _ = ray.wait(list(running), num_returns=1, timeout=CHECK_SECONDS,
                                   fetch_local=True)
                for ref in done:
                    k, host = running.pop(ref)
                    if host is not None:
                        idle.append(host)
                    yield k, self._get(ray, ref, fn)
                if check is not None:
                    check()
            finished = True
        finally:
            if not finished:
                for ref, (_, host) in running.items():
                    if host is None:
                        ray.cancel(ref, force=True)
            for host in hosts:  # its state goes with its process
                ray.kill(host, no_restart=True)

    @staticmethod
    def _get(ray: Any, ref: Any, fn: Callable[..., Any]) -> Any:
        from ray.exceptions import RayActorError, WorkerCrashedError

        try:
            return ray.get(ref)
        except (RayActorError, WorkerCrashedError) as error:
            raise WorkerDied(f"a Ray worker died twice running {getattr(fn, '__qualname__', fn)!r} "
                             f"(once is retried): {error}") from error
        except ray.exceptions.RayTaskError as error:  # the task's own exception, as the other executors raise it
            cause = error.as_instanceof_cause()
            raise cause from None


__all__ = ["RayExecutor", "import_ray"]
