"""Server fixtures: the real app on a temporary SQLite file, with a real job worker."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

warnings.filterwarnings("ignore", message=".*httpx.*")  # starlette's TestClient

from fastapi.testclient import TestClient  # noqa: E402

import tests.server.job_kinds  # noqa: E402, F401  (the test job kinds)
from server.app import create_app  # noqa: E402
from server.settings import Settings  # noqa: E402

LOCAL_CLIENT = ("127.0.0.1", 50000)
FAST_JOBS = {
    "extra_job_modules": ("tests.server.job_kinds",),
    "job_poll_seconds": 0.05,
    "job_progress_seconds": 0.05,
    "job_cancel_grace_seconds": 10.0,  # cooperative cancellation must win even on a loaded machine
    "viser_port": 0,  # any free port: tests run in parallel with other servers
}

ClientFactory = Callable[..., TestClient]


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'server.db'}"


@pytest.fixture
def make_client(db_url: str) -> Iterator[ClientFactory]:
    """``make_client(client=..., **settings)``: a started app (lifespan run) on the test DB."""
    clients: list[TestClient] = []

    def make(client: tuple[str, int] = LOCAL_CLIENT, **overrides: Any) -> TestClient:
        settings = Settings(**{"database_url": db_url, **FAST_JOBS, **overrides})
        # Host 127.0.0.1:8000, as a browser on this machine names the app (a token-less app checks it).
        test_client = TestClient(create_app(settings), base_url="http://127.0.0.1:8000", client=client)
        test_client.__enter__()
        clients.append(test_client)
        return test_client

    yield make
    for test_client in reversed(clients):
        test_client.__exit__(None, None, None)


@pytest.fixture
def client(make_client: ClientFactory) -> TestClient:
    return make_client()


@pytest.fixture
def alice(client: TestClient) -> dict[str, str]:
    """Headers naming the registered labeler alice."""
    assert client.post("/api/labelers", json={"name": "alice"}).status_code == 201
    return {"X-Knotlab-Labeler": "alice"}


def wait_for_job(
    client: TestClient, job_id: int, statuses: set[str], *, timeout: float = 30.0, **params: Any
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(f"/api/jobs/{job_id}", **params).json()
        if job["status"] in statuses:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} did not reach {statuses} in {timeout} s: {job}")
        time.sleep(0.05)


@pytest.fixture(scope="session")
def tiny_library(tiny_library_path: Path) -> Path:
    """The four-segment overhand library of tests/tiny_library.py (built once per session)."""
    return tiny_library_path


def labeling_settings(library: Path, **overrides: Any) -> dict[str, Any]:
    """Settings for an app labelling against ``library``: simulations only on request, viser on any port."""
    return {"library_paths": (("overhand", str(library)),), "auto_simulate": 0, "viser_port": 0, **overrides}


def wait_for_candidates(
    client: TestClient, execution_id: int, segments: set[str], *, timeout: float = 120.0
) -> dict[str, Any]:
    """Poll GET current until the named candidates are done or error; returns the current step."""
    deadline = time.monotonic() + timeout
    while True:
        current = client.get(f"/api/executions/{execution_id}/current").json()
        by_name = {c["segment"]: c for c in current["candidates"]}
        if all(by_name[s]["status"] in ("done", "error") for s in segments):
            return current
        if time.monotonic() > deadline:
            raise AssertionError(f"candidates {segments} not simulated in {timeout} s: {current['progress']}")
        time.sleep(0.1)
