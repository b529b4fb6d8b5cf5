"""SIGKILL the server while a job runs: the job process dies with it, nothing is lost, and after a
restart the job is marked interrupted and can be rerun. The server is a real uvicorn process."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import text

from db.migrate import upgrade_to_head
from db.models import Job
from db.session import create_db_engine, create_session_factory
from tests.db.sample_data import populate

ROOT = Path(__file__).resolve().parents[2]
ALICE = {"X-Knotlab-Labeler": "alice"}


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _process_alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # a zombie has exited; only its parent's wait() is missing


class Server:
    def __init__(self, db_url: str, log_path: Path) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "KNOTLAB_DATABASE_URL": db_url,
            "KNOTLAB_EXTRA_JOB_MODULES": "tests.server.job_kinds",
            "KNOTLAB_JOB_POLL_SECONDS": "0.05",
            "KNOTLAB_JOB_PROGRESS_SECONDS": "0.05",
        }
        self.log_path = log_path
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "uvicorn",
                    "--factory",
                    "server.app:create_app",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    str(self.port),
                ],
                cwd=ROOT,
                env=self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + 30
        while True:
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"server did not start:\n{self.log_path.read_text()}")
            time.sleep(0.1)

    def kill(self, sig: signal.Signals) -> None:
        assert self.process is not None
        self.process.send_signal(sig)
        self.process.wait(15)

    def api(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=10)


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    server = Server(f"sqlite:///{tmp_path / 'restart.db'}", tmp_path / "server.log")
    yield server
    if server.process is not None and server.process.poll() is None:
        server.process.kill()
        server.process.wait(10)


def _wait_job(api: httpx.Client, job_id: int, predicate: Callable[[dict], bool], timeout: float = 30) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        job = api.get(f"/api/jobs/{job_id}").json()
        if predicate(job):
            return job
        assert time.monotonic() < deadline, f"job {job_id} stuck: {job}"
        time.sleep(0.05)


def test_sigkill_during_a_job(server: Server) -> None:
    db_url = server.env["KNOTLAB_DATABASE_URL"]
    upgrade_to_head(db_url)
    engine = create_db_engine(db_url)
    factory = create_session_factory(engine)
    with factory() as session:
        ids = populate(session)  # alice, bob and three labelled executions
    server.start()
    with server.api() as api:
        assert api.post("/api/labelers", json={"name": "carol"}).status_code == 201
        job = api.post(
            "/api/jobs",
            json={"kind": "test_sum", "params": {"numbers": list(range(15)), "step_seconds": 0.1}},
            headers=ALICE,
        ).json()
        _wait_job(api, job["id"], lambda j: j["status"] == "running" and j["progress"] > 0)
    with factory() as session:
        pid = session.get_one(Job, job["id"]).worker_pid
    assert pid is not None and _process_alive(pid)

    server.kill(signal.SIGKILL)
    deadline = time.monotonic() + 10
    while _process_alive(pid):
        assert time.monotonic() < deadline, "the job process outlived the killed server"
        time.sleep(0.05)
    with engine.connect() as connection:
        assert connection.execute(text("PRAGMA integrity_check")).scalar() == "ok"
    with factory() as session:
        orphan = session.get_one(Job, job["id"])
        assert orphan.status == "running" and 0 < orphan.progress < 1  # nobody could record its end

    server.start()
    with server.api() as api:
        interrupted = api.get(f"/api/jobs/{job['id']}").json()
        assert interrupted["status"] == "interrupted"
        assert interrupted["finished_at"] is not None and "rerun" in interrupted["message"]
        assert {labeler["name"] for labeler in api.get("/api/labelers").json()["items"]} == {"alice", "bob", "carol"}
        executions = api.get("/api/executions").json()
        assert sorted(e["id"] for e in executions["items"]) == ids.executions
        assert sum(e["n_committed"] for e in executions["items"]) == 3 + 2 + 4
        rerun = api.post(f"/api/jobs/{job['id']}/rerun", headers=ALICE)
        assert rerun.status_code == 201
        done = _wait_job(api, rerun.json()["id"], lambda j: j["status"] not in ("queued", "running"))
        assert done["status"] == "succeeded" and done["result"] == {"sum": float(sum(range(15))), "n": 15}
    server.kill(signal.SIGTERM)  # graceful: uvicorn runs the lifespan shutdown, then re-raises SIGTERM
    assert "Application shutdown complete" in server.log_path.read_text()
    assert f"marked jobs [{job['id']}] as interrupted" in server.log_path.read_text()
    engine.dispose()
