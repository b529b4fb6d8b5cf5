"""Browser-test fixtures: the app as a real uvicorn process on a free port with a temporary SQLite
database, and Debian's chromium driven by Playwright (headless, SwiftShader for WebGL).

    server   module-scoped ``LiveServer`` (``.url``, ``.api()`` an httpx client, ``.db_url``)
    browser  session-scoped chromium; ``new_page(labeler=...)`` opens an isolated context each
"""

from __future__ import annotations

import importlib.util
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright import sync_api

from tests.tiny_library import SEGMENTS

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-background-networking"]
ARTIFACTS = ROOT / "tests" / "e2e" / "artifacts"  # screenshots, for people to look at

if not Path(CHROMIUM).exists():
    # No browser on this machine: the browser tests are not collected (scripts/setup.sh --test installs it).
    collect_ignore_glob = ["test_*.py"]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class LiveServer:
    """``uvicorn --factory server.app:create_app`` in a subprocess (settings via KNOTLAB_* env)."""

    def __init__(self, db_url: str, log_path: Path, env: dict[str, str] | None = None) -> None:
        self.db_url = db_url
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = log_path
        self.env = {
            **os.environ,
            "KNOTLAB_DATABASE_URL": db_url,
            "KNOTLAB_JOB_POLL_SECONDS": "0.1",
            "KNOTLAB_JOB_PROGRESS_SECONDS": "0.1",
            "KNOTLAB_VISER": "0",  # the labeling servers turn it on (labeling_env)
            **(env or {}),
        }
        self.process: subprocess.Popen[bytes] | None = None

    def start(self, timeout: float = 60.0) -> None:
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "tests.e2e.serve", "--factory", "server.app:create_app",
                 "--host", "127.0.0.1", "--port", str(self.port)],
                cwd=ROOT, env=self.env, stdout=log, stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + timeout
        while True:
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"server did not start:\n{self.log_path.read_text()}")
            time.sleep(0.1)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)

    def api(self, labeler: str | None = None) -> httpx.Client:
        headers = {"X-Knotlab-Labeler": labeler} if labeler else {}
        return httpx.Client(base_url=self.url, timeout=30, headers=headers)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def thread_dump(self) -> str:
        """Every server thread's stack (faulthandler, see ``tests.e2e.serve``), from the log."""
        if self.process is None or self.process.poll() is not None:
            return f"(the server is not running: exit code {None if self.process is None else self.process.returncode})"
        before = len(self.log())
        self.process.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
        return self.log()[before:]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp = tmp_path_factory.mktemp("e2e")
    live = LiveServer(f"sqlite:///{tmp / 'e2e.db'}", tmp / "server.log")
    live.start()
    yield live
    live.stop()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


PageFactory = Callable[..., Any]

# Every message the page shows in #status, kept on window.knotlabSaid: the page clears its notes after
# a few seconds, and a test that times out should still say what the page told the labeller.
SAID_RECORDER = """
window.knotlabSaid = [];
document.addEventListener("DOMContentLoaded", () => {
  const box = document.getElementById("status");
  if (!box) return;
  new MutationObserver(() => {
    if (box.textContent) window.knotlabSaid.push(`${(performance.now() / 1000).toFixed(1)} s: ${box.textContent}`);
  }).observe(box, { childList: true, characterData: true, subtree: true });
});
"""


@pytest.fixture
def new_page(browser: Any) -> Iterator[PageFactory]:
    """``new_page(labeler=None, viewport=...)``: a page in its own browser context (own storage),
    with the labeler preselected in local storage. Console errors are collected on ``page.errors``,
    requests without an answer yet on ``page.in_flight`` (see ``pending_requests``)."""
    contexts: list[Any] = []

    def make(*, labeler: str | None = None, width: int = 1400, height: int = 900) -> Any:
        context = browser.new_context(viewport={"width": width, "height": height})
        if labeler:
            context.add_init_script(f"localStorage.setItem('knotlab.labeler', {labeler!r});")
        context.add_init_script(SAID_RECORDER)
        contexts.append(context)
        page = context.new_page()
        page.errors = []
        page.on("pageerror", lambda error: page.errors.append(str(error)))
        page.on("console", lambda msg: page.errors.append(msg.text) if msg.type == "error" else None)
        page.in_flight = {}  # request -> when it was sent: what a page that waits is waiting for
        page.on("request", lambda request: page.in_flight.__setitem__(request, time.monotonic()))
        page.on("requestfinished", lambda request: page.in_flight.pop(request, None))
        page.on("requestfailed", lambda request: page.in_flight.pop(request, None))
        page.set_default_timeout(15000)
        return page

    yield make
    for context in contexts:
        context.close()


def pending_requests(page: Any) -> list[str]:
    """The page's requests that have no answer yet (event streams aside), oldest first, with their age."""
    now = time.monotonic()
    return [f"{request.method} {request.url} ({now - sent:.1f} s)"
            for request, sent in sorted(page.in_flight.items(), key=lambda item: item[1])
            if request.resource_type != "eventsource"]


def screenshot(page: Any, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=False)
    return path


# ---------------------------------------------------------------- labeling: a server with a tiny library

TINY_SEGMENTS = SEGMENTS  # seg00..02 tie the overhand


@pytest.fixture(scope="session")
def tiny_library_file(tiny_library_path: Path) -> Path:
    """tests/tiny_library's four scripted overhand segments (built once per session)."""
    return tiny_library_path


def labeling_env(library: Path) -> dict[str, str]:
    return {
        "KNOTLAB_LIBRARY_PATHS": f"overhand={library}",
        "KNOTLAB_SIM_WORKERS": "2",
        "KNOTLAB_VISER_PORT": "0",
        "KNOTLAB_VISER": "1" if importlib.util.find_spec("server.viewer") else "0",
    }


@pytest.fixture(scope="module")
def labeling_server(tmp_path_factory: pytest.TempPathFactory, tiny_library_file: Path) -> Iterator[LiveServer]:
    tmp = tmp_path_factory.mktemp("labeling")
    live = LiveServer(f"sqlite:///{tmp / 'labeling.db'}", tmp / "server.log", env=labeling_env(tiny_library_file))
    live.start(timeout=120)
    with live.api() as api:
        for name in ("alice", "bob"):
            assert api.post("/api/labelers", json={"name": name}).status_code in (201, 409)
    yield live
    live.stop()


def add_bias_cost_model(db_url: str, library_path: Path, weight_of: dict[str, float]) -> int:
    """A bias_cost Q-model row of the loaded tiny overhand library: ``weight_of`` names the nonzero
    feature weights (e.g. ``{"bias[seg01]": 5.0}``). Returns its id."""
    import numpy as np
    from sqlalchemy import select

    from core.demos.library import read_library
    from core.learning.features import FeatureExtractor
    from core.learning.mmqe import MMQEParams
    from core.learning.qmodel import QModel
    from db.models import Library, TrainedModel
    from db.session import create_db_engine, create_session_factory

    extractor = FeatureExtractor(read_library(library_path), "bias_cost")
    names = list(extractor.feature_names)
    weights = np.zeros(len(names))
    for name, weight in weight_of.items():
        weights[names.index(name)] = weight
    model = QModel(weights, tuple(names), MMQEParams(), provenance={"features": extractor.spec()})
    engine = create_db_engine(db_url)
    try:
        with create_session_factory(engine)() as session:
            library_id = session.scalars(select(Library.id).where(Library.task == "overhand")).one()
            row = TrainedModel(task="overhand", feature_set="bias_cost", C=100.0, D=1.0, weights=weights,
                               parameters={"qmodel": model.to_dict()}, library_id=library_id)
            session.add(row)
            session.commit()
            return row.id
    finally:
        engine.dispose()
