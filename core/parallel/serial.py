"""``SerialExecutor``: everything in this process, one task at a time (``core.parallel.executor``).

Its map builds the worker state once, checks ``check`` before every item and, through
``checkpoint()``, wherever the work calls it (before every simulated action).
"""

from __future__ import annotations

import concurrent.futures as cf
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from core.parallel.executor import Check, Order, WorkerSetup, call_task, checking, close_state


class SerialExecutor:
    workers = 1

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> cf.Future[Any]:
        """Runs ``fn(*args)`` now; returns its finished future."""
        future: cf.Future[Any] = cf.Future()
        future.set_running_or_notify_cancel()
        try:
            future.set_result(fn(*args))
        except Exception as error:  # noqa: BLE001 - the future carries it, as a pool's would
            future.set_exception(error)
        return future

    def map(self, fn: Callable[..., Any], items: Iterable[Any], *, setup: WorkerSetup | None = None,
            check: Check | None = None, order: Order = "completion") -> Iterator[tuple[int, Any]]:
        # one at a time: completion order is input order
        with checking(check):
            state = setup.build() if setup is not None else None
            try:
                for k, item in enumerate(items):
                    if check is not None:
                        check()
                    yield k, call_task(state, fn, (item,), setup is not None)
            finally:
                close_state(state)

    def close(self) -> None:
        pass

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["SerialExecutor"]
