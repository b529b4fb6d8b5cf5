"""Pool workers end with their parent (core.parallel.worker_guard)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

# A parent that starts a guarded spawned worker, prints the worker's pid and dies without cleanup.
PARENT = """
import multiprocessing as mp, os, time
from core.parallel.worker_guard import exit_with_parent

pool = mp.get_context("spawn").Pool(1, initializer=INITIALIZER)
busy = pool.apply_async(time.sleep, (60,))
print(pool._pool[0].pid, flush=True)
time.sleep(3)  # the worker is started and busy sleeping now
os._exit(0)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _orphan(initializer: str) -> int:
    """The pid of a busy worker whose parent died, started with ``initializer``."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    code = PARENT.replace("INITIALIZER", initializer)
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=root, stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    worker = int(parent.stdout.readline())
    parent.wait(timeout=60)  # not the pipe: the worker holds it open while it lives
    parent.stdout.close()
    return worker


def test_a_busy_worker_exits_when_its_parent_dies() -> None:
    worker = _orphan("exit_with_parent")
    deadline = time.monotonic() + 10
    while _alive(worker):
        assert time.monotonic() < deadline, "the orphaned worker kept running"
        time.sleep(0.1)


def test_without_the_guard_it_would_keep_running() -> None:  # the case the guard is for
    worker = _orphan("None")
    try:
        time.sleep(2)
        assert _alive(worker)
    finally:
        os.kill(worker, 9)


# The same with the local executor's own workers (core.parallel.local): a parent killed mid-task.
EXECUTOR_PARENT = """
import os, time
from core.parallel.local import LocalExecutor

executor = LocalExecutor(workers=1)
busy = executor.submit(time.sleep, 60)
while not executor.worker_pids():
    time.sleep(0.05)
print(executor.worker_pids()[0], flush=True)
time.sleep(3)  # the worker is started and busy sleeping now
os._exit(0)
"""


def test_local_executor_workers_exit_when_their_parent_dies() -> None:
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    parent = subprocess.Popen([sys.executable, "-c", EXECUTOR_PARENT], cwd=root, stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    worker = int(parent.stdout.readline())
    parent.wait(timeout=60)
    parent.stdout.close()
    deadline = time.monotonic() + 10
    while _alive(worker):
        assert time.monotonic() < deadline, "the orphaned worker kept running"
        time.sleep(0.1)
