"""The candidate simulation's workers (server.labeling.simulator on a core.parallel local executor): a
worker killed mid-job is replaced and the job re-run; stopping kills running work at once."""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
import time
from pathlib import Path

import pytest

from db.session import create_db_engine, create_session_factory
from server.labeling.simulator import SimulationService
from tests.core.parallel.test_executors import _alive, _wait_for_pids_of


def pid_then_sleep(directory: str, name: str, seconds: float) -> int:
    """Runs in a worker: write its pid to ``<directory>/<name>.pid`` (appending), sleep, return the pid."""
    with open(Path(directory, f"{name}.pid"), "a") as f:
        f.write(f"{os.getpid()}\n")
    time.sleep(seconds)
    return os.getpid()


def test_a_killed_simulation_worker_is_replaced_and_its_job_rerun(db_url: str, tmp_path: Path) -> None:
    simulator = SimulationService(create_session_factory(create_db_engine(db_url)), workers=1, max_frames=10)
    simulator.start()
    try:
        job = simulator.run_in_background(pid_then_sleep, str(tmp_path), "0", 2.0)
        first = int(_wait_for_pids_of(tmp_path, 0).split()[0])
        os.kill(first, signal.SIGKILL)
        second = job.result(timeout=120)
        assert second != first and [int(p) for p in (tmp_path / "0.pid").read_text().split()] == [first, second]
        long = simulator.run_in_background(pid_then_sleep, str(tmp_path), "1", 120.0)
        pid = int(_wait_for_pids_of(tmp_path, 1).split()[0])
    finally:
        t0 = time.monotonic()
        simulator.stop()
    assert time.monotonic() - t0 < 15 and not _alive(pid)  # not waited for
    with pytest.raises((RuntimeError, cf.CancelledError)):
        long.result(timeout=10)
