"""``LocalExecutor``: a pool of spawned worker processes on this machine that owns its processes.

Why not ``concurrent.futures`` or ``multiprocessing.Pool``: neither can stop a running call (they were
stopped through their private ``_processes``) nor tells which task a dead worker was running. Here
the parent hands each worker one task at a time over the worker's own pipe, so it always knows what
each worker runs: a task whose worker died is run once more on a replacement, a cancelled map's
workers are killed at once, and at most ``workers`` tasks run.

Workers are ``spawn`` ed (the batch registration runs numba/OpenMP, which is not fork-safe), started
when work first arrives, kept for the executor's life (a map's setup state is dropped when the map
ends) and exit with their parent (``core.parallel.worker_guard``). One dispatcher thread does all
pipe and process work; callers only queue tasks and commands for it.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import itertools
import multiprocessing as mp
import threading
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import Any

from core.parallel.executor import (
    CHECK_SECONDS,
    Check,
    Order,
    WorkerDied,
    WorkerSetup,
    call_task,
    close_state,
    in_input_order,
)

_SPAWN = mp.get_context("spawn")
_KILL_WAIT_SECONDS = 5.0


# ----------------------------------------------------------------------------------------------
# Inside a worker


def _worker_main(conn: Connection) -> None:
    """Messages in: ("run", task id, context id, setup or None, fn, args), ("drop", context id).
    Out: ("ok" | "error", task id, result or exception)."""
    import signal

    from core.parallel.worker_guard import exit_with_parent

    exit_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent stops us
    states: dict[int, Any] = {}
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent closed the pipe: done
            return
        if message[0] == "drop":
            close_state(states.pop(message[1], None))
            continue
        _, task_id, ctx_id, setup, fn, args = message
        try:
            if ctx_id is not None and ctx_id not in states:
                states[ctx_id] = setup.build()
            reply: tuple[str, int, Any] = ("ok", task_id, call_task(states.get(ctx_id), fn, args, ctx_id is not None))
        except BaseException as error:  # noqa: BLE001 - sent to the parent, which raises it
            reply = ("error", task_id, error)
        try:
            conn.send(reply)
        except Exception:  # noqa: BLE001 - an unpicklable result or exception: send its text
            text = "".join(traceback.format_exception(reply[2])) if reply[0] == "error" else repr(type(reply[2]))
            conn.send(("error", task_id, RuntimeError(f"could not send the task's {reply[0]} back: {text}")))


# ----------------------------------------------------------------------------------------------
# The parent's bookkeeping


@dataclass(eq=False)
class _Context:
    """One map's setup (None for plain submissions never has a context)."""

    id: int
    setup: WorkerSetup
    aborted: bool = False


@dataclass(eq=False)
class _Task:
    id: int
    ctx: _Context | None
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    future: cf.Future[Any] = field(default_factory=cf.Future)
    attempts: int = 0


@dataclass(eq=False)
class _Worker:
    process: BaseProcess
    conn: Connection
    task: _Task | None = None
    contexts: set[int] = field(default_factory=set)
    killed: bool = False


class LocalExecutor:
    """``workers`` spawned processes (see the module docstring and ``core.parallel.executor``)."""

    def __init__(self, *, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._lock = threading.Lock()
        self._queue: collections.deque[_Task] = collections.deque()
        self._commands: list[Callable[[], None]] = []  # run by the dispatcher thread
        self._pool: list[_Worker] = []
        self._ids = itertools.count()
        self._closed = False
        self._wake_r, self._wake_w = _SPAWN.Pipe(duplex=False)
        self._thread: threading.Thread | None = None

    # -- the interface ----------------------------------------------------------------------------

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> cf.Future[Any]:
        return self._enqueue(_Task(next(self._ids), None, fn, args))

    def map(self, fn: Callable[..., Any], items: Iterable[Any], *, setup: WorkerSetup | None = None,
            check: Check | None = None, order: Order = "completion") -> Iterator[tuple[int, Any]]:
        pairs = self._map(fn, list(items), setup, check)
        return in_input_order(pairs) if order == "input" else pairs

    def close(self) -> None:
        """Kill every worker now; queued and running work fails with ``cf.CancelledError``."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            thread = self._thread
        if thread is None:  # never used: no workers, no dispatcher
            self._wake_r.close()
            self._wake_w.close()
            return
        self._wake()
        thread.join()

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def worker_pids(self) -> list[int]:
        """The pids of the live workers (for tests and diagnostics)."""
        with self._lock:
            return [w.process.pid for w in self._pool if w.process.pid is not None and not w.killed]

    # -- maps -------------------------------------------------------------------------------------

    def _map(self, fn: Callable[..., Any], items: list[Any], setup: WorkerSetup | None,
             check: Check | None) -> Iterator[tuple[int, Any]]:
        if setup is None:
            futures = {self.submit(fn, item): k for k, item in enumerate(items)}
            ctx = None
        else:
            ctx = _Context(next(self._ids), setup)
            futures = {self._enqueue(_Task(next(self._ids), ctx, fn, (item,))): k for k, item in enumerate(items)}
        finished = False
        try:
            pending = set(futures)
            while pending:
                done, pending = cf.wait(pending, timeout=CHECK_SECONDS, return_when=cf.FIRST_COMPLETED)
                for future in sorted(done, key=futures.__getitem__):
                    yield futures[future], future.result()
                if check is not None:
                    check()
            finished = True
        finally:
            if not finished:  # an error, a cancellation or an abandoned iteration: stop the rest now
                self._abort([f for f in futures if not f.done()], ctx)
            if ctx is not None:
                self._command(lambda: self._drop(ctx))

    def _abort(self, futures: list[cf.Future[Any]], ctx: _Context | None) -> None:
        """Cancel the queued ones, kill the workers running the others, and wait until they are dead."""
        wanted = set(futures)
        dead = threading.Event()

        def run() -> None:
            if ctx is not None:
                ctx.aborted = True
            with self._lock:
                queued = [t for t in self._queue if t.future in wanted]
                for task in queued:
                    self._queue.remove(task)
            for task in queued:
                if not task.future.cancel():  # a re-run waiting for a new worker is running already
                    task.future.set_exception(cf.CancelledError())
            victims = [w for w in self._pool if w.task is not None and w.task.future in wanted]
            self._kill(victims)
            dead.set()

        if self._command(run):
            dead.wait(timeout=_KILL_WAIT_SECONDS * 4)  # bounded: the dispatcher may be gone with an error

    # -- talking to the dispatcher ----------------------------------------------------------------

    def _enqueue(self, task: _Task) -> cf.Future[Any]:
        with self._lock:
            if self._closed:
                raise RuntimeError("the executor is closed")
            self._queue.append(task)
            self._ensure_thread()
        self._wake()
        return task.future

    def _command(self, command: Callable[[], None]) -> bool:
        with self._lock:
            if self._closed or self._thread is None:
                return False
            self._commands.append(command)
        self._wake()
        return True

    def _ensure_thread(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._dispatch, name="local-executor", daemon=True)
            self._thread.start()

    def _wake(self) -> None:
        self._wake_w.send_bytes(b".")

    # -- the dispatcher thread --------------------------------------------------------------------

    def _dispatch(self) -> None:
        try:
            while True:
                with self._lock:
                    commands, self._commands = self._commands, []
                    closed = self._closed
                for command in commands:
                    command()
                if closed:
                    break
                self._assign()
                waitables: list[Any] = [self._wake_r]
                for w in self._pool:
                    waitables += [w.conn, w.process.sentinel]
                for ready in wait(waitables):
                    if ready is self._wake_r:
                        while self._wake_r.poll():
                            self._wake_r.recv_bytes()
                for w in list(self._pool):
                    self._service(w)
        finally:
            self._shutdown()

    def _assign(self) -> None:
        """Hand queued tasks to idle workers, starting workers as needed."""
        while True:
            with self._lock:
                if not self._queue:
                    return
                task = self._queue[0]
            idle = next((w for w in self._pool if w.task is None), None)
            if idle is None:
                if len(self._pool) >= self.workers:
                    return
                idle = self._start_worker()
            with self._lock:
                self._queue.popleft()
            if task.attempts == 0 and not task.future.set_running_or_notify_cancel():
                continue  # cancelled while queued
            if task.ctx is not None and task.ctx.aborted:
                task.future.set_exception(cf.CancelledError())
                continue
            setup = None
            if task.ctx is not None and task.ctx.id not in idle.contexts:
                setup = task.ctx.setup
                idle.contexts.add(task.ctx.id)
            try:
                idle.conn.send(("run", task.id, None if task.ctx is None else task.ctx.id, setup, task.fn, task.args))
            except Exception as error:  # noqa: BLE001 - unpicklable arguments: this task's error
                if task.ctx is not None and setup is not None:
                    idle.contexts.discard(task.ctx.id)
                task.future.set_exception(error)
                continue
            idle.task = task

    def _start_worker(self) -> _Worker:
        parent, child = _SPAWN.Pipe()
        process = _SPAWN.Process(target=_worker_main, args=(child,), name="knotlab-worker", daemon=True)
        process.start()
        child.close()
        worker = _Worker(process, parent)
        with self._lock:
            self._pool.append(worker)
        return worker

    def _service(self, w: _Worker) -> None:
        """Take ``w``'s reply if there is one; notice its death."""
        try:
            while w.conn.poll():
                status, task_id, value = w.conn.recv()
                task, w.task = w.task, None
                if task is None or task.id != task_id:
                    continue
                if status == "ok":
                    task.future.set_result(value)
                else:
                    task.future.set_exception(value)
        except (EOFError, OSError):
            pass  # died mid-reply: the sentinel says so
        if w.process.is_alive():
            return
        self._bury(w)

    def _bury(self, w: _Worker) -> None:
        w.process.join()
        w.conn.close()
        with self._lock:
            self._pool.remove(w)
        task, w.task = w.task, None
        if task is None:
            return
        if w.killed or (task.ctx is not None and task.ctx.aborted):
            task.future.set_exception(cf.CancelledError())
        elif task.attempts == 0:  # most likely not the task's fault: once more, first in line
            task.attempts += 1
            with self._lock:
                self._queue.appendleft(task)
        else:
            task.future.set_exception(WorkerDied(
                f"worker process {w.process.pid} died (exit code {w.process.exitcode}) running "
                f"{getattr(task.fn, '__qualname__', task.fn)!r}, which had already lost a worker once"))

    def _drop(self, ctx: _Context) -> None:
        for w in self._pool:
            if ctx.id in w.contexts:
                w.contexts.discard(ctx.id)
                with contextlib.suppress(OSError):  # dead: its state went with it
                    w.conn.send(("drop", ctx.id))

    def _kill(self, victims: list[_Worker]) -> None:
        for w in victims:
            w.killed = True
            w.process.kill()  # a simulation takes seconds to minutes: do not wait for it
        for w in victims:
            w.process.join(_KILL_WAIT_SECONDS)
            self._bury(w)

    def _shutdown(self) -> None:
        self._kill(list(self._pool))
        with self._lock:
            queued, self._queue = list(self._queue), collections.deque()
        for task in queued:
            if not task.future.cancel():
                task.future.set_exception(cf.CancelledError())
        self._wake_r.close()
        self._wake_w.close()


__all__ = ["LocalExecutor"]
