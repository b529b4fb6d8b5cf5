"""The one interface through which knotlab runs work in parallel (``Executor``), and how to get one.

Index letters: k = item (its position in the items of a ``map``).

Two ways in:

- ``submit(fn, *args)`` -> ``concurrent.futures.Future``: one call, queued first come first served;
  a future cancelled while queued never runs (the labeling page's candidate simulation).
- ``map(fn, items, setup=WorkerSetup(make, args), check=...)``: every item, yielded as
  ``(k, result)`` pairs in completion order (``order="input"``: in item order). With ``setup`` each
  worker calls ``make(*args)`` once and then ``fn(state, item)`` per item, so a worker holds the
  library, registrar or policy once, not one copy per task (a state with a ``close()`` is closed
  when the map ends). ``check`` (e.g. a job's ``ProgressReporter.check_cancelled``) is called at
  least every ``CHECK_SECONDS`` while the map waits; whatever it raises stops the map's running
  work at once (workers are killed, not waited for) and propagates. Leaving the iteration early
  stops the rest the same way.

Implementations (``make_executor``): ``serial`` (this process, ``core.parallel.serial``), ``local``
(spawned processes of this machine, the default, ``core.parallel.local``) and ``ray`` (a Ray cluster
or a local Ray, ``core.parallel.ray_executor``; the optional extra ``pip install -e '.[ray]'``).
``fn``, ``make`` and their arguments must be picklable (module-level functions) for the last two.

Failures: a worker that dies (killed, crashed in native code) loses no finished result; the task it
was running is run once more on a replacement worker (tasks are deterministic functions of their
inputs), and fails with ``WorkerDied`` if that worker dies too.

In serial runs ``checkpoint()`` calls the running map's ``check`` (``core.benchmark.mdp.Transition``
calls it before every action), so that a cancelled job stops within one simulation.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import contextvars
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, get_args

ExecutorKind = Literal["serial", "local", "ray"]
EXECUTOR_KINDS: tuple[ExecutorKind, ...] = get_args(ExecutorKind)
Order = Literal["completion", "input"]
Check = Callable[[], None]

CHECK_SECONDS = 1.0  # how often a waiting map calls its check
RAY_INSTALL_HINT = "install the optional extra: pip install -e '.[ray]' (or: pip install ray==2.60.0)"


class WorkerDied(RuntimeError):
    """A worker died running a task, twice (the original worker and its replacement)."""


class ExecutorUnavailable(RuntimeError):
    """The executor asked for cannot be made here (e.g. ``ray`` is not installed)."""


@dataclass(frozen=True)
class WorkerSetup:
    """What each worker builds once for a map: ``make(*args)``, passed to every call as ``fn(state, item)``."""

    make: Callable[..., Any]
    args: tuple[Any, ...] = field(default=())

    def build(self) -> Any:
        return self.make(*self.args)


class Executor(Protocol):
    """See the module docstring. ``workers``: how many tasks run at the same time."""

    workers: int

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> cf.Future[Any]: ...

    def map(self, fn: Callable[..., Any], items: Iterable[Any], *, setup: WorkerSetup | None = None,
            check: Check | None = None, order: Order = "completion") -> Iterator[tuple[int, Any]]: ...

    def close(self) -> None:
        """Stop every worker now; queued and running work fails (``cf.CancelledError``)."""
        ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc: object) -> None: ...


def close_state(state: Any) -> None:
    """Close a worker's setup state if it has a ``close()`` (a transition's PyBullet world)."""
    close = getattr(state, "close", None)
    if callable(close):
        close()


def call_task(state: Any, fn: Callable[..., Any], args: tuple[Any, ...], with_state: bool) -> Any:
    """How every executor calls a task: ``fn(state, *args)`` in a map with setup, else ``fn(*args)``."""
    return fn(state, *args) if with_state else fn(*args)


def in_input_order(pairs: Iterator[tuple[int, Any]]) -> Iterator[tuple[int, Any]]:
    """``(k, result)`` pairs of items 0, 1, ... in order, from pairs in any order (buffered)."""
    waiting: dict[int, Any] = {}
    next_k = 0
    for k, result in pairs:
        waiting[k] = result
        while next_k in waiting:
            yield next_k, waiting.pop(next_k)
            next_k += 1


# ----------------------------------------------------------------------------------------------
# Checkpoints of serial runs

_CHECK: contextvars.ContextVar[Check | None] = contextvars.ContextVar("knotlab_parallel_check", default=None)


def checkpoint() -> None:
    """Call the check of the serial map running in this thread (no-op elsewhere, e.g. in workers)."""
    check = _CHECK.get()
    if check is not None:
        check()


@contextlib.contextmanager
def checking(check: Check | None) -> Iterator[None]:
    """Make ``checkpoint()`` call ``check`` inside this block."""
    token = _CHECK.set(check)
    try:
        yield
    finally:
        _CHECK.reset(token)


# ----------------------------------------------------------------------------------------------
# Choosing one


def default_workers() -> int:
    return os.cpu_count() or 1


def make_executor(*, kind: ExecutorKind = "local", workers: int | None = None, ray_address: str | None = None,
                  single_process_serial: bool = True) -> Executor:
    """An executor of ``kind`` with ``workers`` parallel tasks (default: this machine's cores; with
    ``ray``: the cluster's CPUs). ``single_process_serial``: ``local`` with one worker runs in this
    process (as the commands always did). ``ray_address``: a running cluster ("auto", "ray://host:10001",
    "host:6379"); None starts a local Ray."""
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"unknown executor {kind!r}: one of {', '.join(EXECUTOR_KINDS)}")
    if ray_address is not None and kind != "ray":
        raise ValueError(f"a Ray address is for the ray executor, not {kind!r}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if kind == "ray":
        from core.parallel.ray_executor import RayExecutor

        return RayExecutor(workers=workers, address=ray_address)
    n = workers or default_workers()
    if kind == "serial" or (n == 1 and single_process_serial):
        from core.parallel.serial import SerialExecutor

        return SerialExecutor()
    from core.parallel.local import LocalExecutor

    return LocalExecutor(workers=n)


__all__ = ["CHECK_SECONDS", "EXECUTOR_KINDS", "Executor", "ExecutorKind", "ExecutorUnavailable", "Order",
           "WorkerDied", "WorkerSetup", "call_task", "checking", "checkpoint", "close_state", "default_workers",
           "in_input_order", "make_executor"]
