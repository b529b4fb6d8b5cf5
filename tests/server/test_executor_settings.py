"""Where the server's jobs and candidate simulations run: KNOTLAB_EXECUTOR / KNOTLAB_RAY_ADDRESS."""

from __future__ import annotations

import pytest

from core.parallel.local import LocalExecutor
from core.parallel.serial import SerialExecutor
from server.jobs.executor import job_executor, job_workers
from server.settings import Settings, executor_from_env, settings_from_env


def test_the_executor_settings_are_read_and_checked() -> None:
    assert (Settings().executor, Settings().ray_address) == ("local", None)
    s = settings_from_env({"KNOTLAB_EXECUTOR": "ray", "KNOTLAB_RAY_ADDRESS": "ray://head:10001"})
    assert (s.executor, s.ray_address) == ("ray", "ray://head:10001")
    assert executor_from_env({"KNOTLAB_EXECUTOR": "serial"}) == ("serial", None)
    with pytest.raises(ValueError, match="KNOTLAB_EXECUTOR='dask'"):
        settings_from_env({"KNOTLAB_EXECUTOR": "dask"})
    with pytest.raises(ValueError, match="needs the ray executor"):
        settings_from_env({"KNOTLAB_RAY_ADDRESS": "auto"})


def test_job_processes_make_the_configured_executor(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("KNOTLAB_EXECUTOR", "local")
    assert job_workers(None, 1) == 1 and job_workers(3, 10) == 3 and job_workers(8, 2) == 2
    with job_executor(1) as one, job_executor(2) as two:
        assert isinstance(one, SerialExecutor)  # in the job's own process: cancellation checked per action
        assert isinstance(two, LocalExecutor) and two.workers == 2
    monkeypatch.setenv("KNOTLAB_EXECUTOR", "ray")
    assert job_workers(None, 50) is None  # the cluster's CPUs
    monkeypatch.setenv("KNOTLAB_EXECUTOR", "serial")
    with job_executor(4) as serial:
        assert isinstance(serial, SerialExecutor)
