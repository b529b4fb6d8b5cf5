"""The executors of core.parallel: same results, setup once per worker, errors, cancellation, dead workers."""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from core.parallel.executor import WorkerDied, WorkerSetup, checking, checkpoint, make_executor
from core.parallel.local import LocalExecutor
from core.parallel.serial import SerialExecutor
from tests.core.parallel.tasks import add_offset, fail, offset_state, pid_then_sleep


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_for_pids(directory: Path, n: int, timeout: float = 60.0) -> list[int]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        files = sorted(directory.glob("*.pid"))
        if len(files) >= n and all(f.read_text() for f in files):
            return [int(f.read_text()) for f in files]
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} tasks started in {timeout} s")


def test_make_executor_kinds() -> None:
    assert isinstance(make_executor(kind="serial"), SerialExecutor)
    assert isinstance(make_executor(kind="local", workers=1), SerialExecutor)  # as the commands always did
    local = make_executor(kind="local", workers=3)
    assert isinstance(local, LocalExecutor) and local.workers == 3
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor(kind="dask")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="Ray address"):
        make_executor(kind="local", ray_address="auto")


def test_serial_and_local_maps_agree_and_set_up_once_per_worker() -> None:
    setup = WorkerSetup(offset_state, (10,))
    serial = dict(SerialExecutor().map(add_offset, range(8), setup=setup))
    with LocalExecutor(workers=2) as local:
        pooled = dict(local.map(add_offset, range(8), setup=setup))
        in_order = [k for k, _ in local.map(add_offset, range(8), setup=setup, order="input")]
        assert local.submit(pow, 2, 5).result(timeout=30) == 32
    assert [serial[k][0] for k in range(8)] == [pooled[k][0] for k in range(8)] == list(range(10, 18))
    assert in_order == list(range(8))
    # one state per worker, serving several items: not one copy per task
    by_pid: dict[int, list[int]] = {}
    for _, pid, served_before in pooled.values():
        by_pid.setdefault(pid, []).append(served_before)
    assert len(by_pid) <= 2 and sorted(c for calls in by_pid.values() for c in calls) != [0] * 8
    for calls in by_pid.values():
        assert sorted(calls) == list(range(len(calls)))


def test_task_errors_propagate_and_queued_futures_cancel() -> None:
    with pytest.raises(ValueError, match="bad item 1"):
        list(SerialExecutor().map(fail, [1]))
    with LocalExecutor(workers=1) as local:
        with pytest.raises(ValueError, match="bad item 3"):
            list(local.map(fail, [3, 4]))
        busy = local.submit(time.sleep, 1.0)
        queued = local.submit(pow, 3, 2)
        assert queued.cancel() and queued.cancelled()
        busy.result(timeout=30)
        assert local.submit(pow, 3, 2).result(timeout=30) == 9


def kill_when_started(directory: Path, k: int, killed: list[int]) -> threading.Thread:
    """A thread that kill -9s the worker running item ``k`` as soon as it has started (it sleeps then)
    and appends its pid to ``killed``."""
    def run() -> None:
        pid = int(_wait_for_pids_of(directory, k))
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _wait_for_pids_of(directory: Path, k: int, timeout: float = 60.0) -> str:
    t0 = time.monotonic()
    path = directory / f"{k}.pid"
    while time.monotonic() - t0 < timeout:
        if path.exists() and (text := path.read_text()):
            return text
        time.sleep(0.02)
    raise AssertionError(f"item {k} did not start in {timeout} s")


def test_a_killed_local_worker_loses_nothing(tmp_path: Path) -> None:
    """kill -9 of a worker mid-run: its task runs again on a replacement, every result arrives once."""
    items = [(k, str(tmp_path), 2.0 if k == 0 else 0.05) for k in range(6)]
    with LocalExecutor(workers=2) as local:
        killed: list[int] = []
        killer = kill_when_started(tmp_path, 0, killed)
        got = dict(local.map(pid_then_sleep, items, setup=WorkerSetup(offset_state, (100,))))
        killer.join()
    assert sorted(got) == list(range(6)) and [got[k][0] for k in range(6)] == [100 + k for k in range(6)]
    assert killed and got[0][1] != killed[0]  # item 0 was finished by another (the replacement) worker


def test_a_worker_that_dies_twice_fails_with_a_clear_message() -> None:
    with LocalExecutor(workers=1) as local, pytest.raises(WorkerDied, match="died .*already lost a worker once"):
        local.submit(os._exit, 3).result(timeout=60)


def test_a_failing_check_stops_the_running_workers_at_once(tmp_path: Path) -> None:
    class Cancelled(Exception):
        pass

    started = time.monotonic()

    def check() -> None:
        if list(tmp_path.glob("*.pid")) and time.monotonic() - started > 0.5:
            raise Cancelled

    items = [(k, str(tmp_path), 60.0) for k in range(4)]
    with LocalExecutor(workers=2) as local:
        with pytest.raises(Cancelled):
            list(local.map(pid_then_sleep, items, setup=WorkerSetup(offset_state, (0,)), check=check))
        pids = [int(f.read_text()) for f in tmp_path.glob("*.pid")]
        assert pids and not any(_alive(p) for p in pids)  # killed, not left sleeping for a minute
        assert time.monotonic() - started < 30
        assert local.submit(pow, 2, 3).result(timeout=30) == 8  # and the executor goes on with new workers


def test_close_kills_running_submissions_at_once(tmp_path: Path) -> None:
    """What the labeling page's stop needs: a running simulation is not waited for."""
    local = LocalExecutor(workers=1)
    running = local.submit(pid_then_sleep, offset_state(0), (0, str(tmp_path), 60.0))
    queued = local.submit(pow, 2, 2)
    pid = int(_wait_for_pids_of(tmp_path, 0))
    t0 = time.monotonic()
    local.close()
    assert time.monotonic() - t0 < 10 and not _alive(pid)
    with pytest.raises(cf.CancelledError):
        running.result(timeout=1)
    assert queued.cancelled()
    with pytest.raises(RuntimeError, match="closed"):
        local.submit(pow, 2, 2)


def test_serial_checkpoints_call_the_maps_check() -> None:
    calls: list[int] = []
    checkpoint()  # no map: nothing to call
    with checking(lambda: calls.append(1)):
        checkpoint()
    assert calls == [1]
    seen: list[int] = []

    def check() -> None:
        seen.append(len(seen))
        if len(seen) > 2:  # the first item's check before it, its checkpoint inside it, then the second's
            raise cf.CancelledError

    with pytest.raises(cf.CancelledError):
        list(SerialExecutor().map(_checkpointed, [1, 2, 3], check=check))
    assert seen == [0, 1, 2]


def _checkpointed(x: int) -> int:
    checkpoint()
    return x
