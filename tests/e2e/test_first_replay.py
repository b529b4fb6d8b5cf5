"""Issue 20 in a real browser: a tab opened on an execution whose candidates are already simulated
(deep link, Resume) shows the first replay in the 3-D view, not only on the page's slider; a
token-mode server greets a page without its token with how to get in, lets it in with ``#token=``,
and keeps the token out of URLs and the log; the "server cannot be reached" line clears when the
server is back; rows updated live keep their Q-values and the model's pick is shown wherever it ranks.
No candidate is simulated here (replays are written into the database; model scores into answers)."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import TINY_SEGMENTS, LiveServer, PageFactory, labeling_env, screenshot
from tests.server.test_viewer import fake_replay

TOKEN = "e2e-token-0123456789"


@pytest.fixture(scope="module")
def quiet_server(tmp_path_factory: pytest.TempPathFactory, tiny_library_file: Path) -> Iterator[LiveServer]:
    """The tiny library and viser, but no simulation unless asked (the test writes the replay)."""
    tmp = tmp_path_factory.mktemp("first-replay")
    env = {**labeling_env(tiny_library_file), "KNOTLAB_AUTO_SIMULATE": "0", "KNOTLAB_PREPARE_AHEAD": "0",
           "KNOTLAB_SIM_WORKERS": "1"}
    live = LiveServer(f"sqlite:///{tmp / 'first.db'}", tmp / "server.log", env=env)
    live.start(timeout=120)
    yield live
    live.stop()


def _viewer_playing(server: LiveServer, execution_id: int) -> list[Any]:
    with server.api() as api:
        return [c["playing"] for c in api.get("/api/viewer/clients").json() if c["execution_id"] == execution_id]


def test_a_deep_link_shows_the_first_replay_in_the_3d_view(quiet_server: LiveServer, new_page: PageFactory) -> None:
    with quiet_server.api(labeler="alice") as api:
        assert api.post("/api/labelers", json={"name": "alice"}).status_code in (201, 409)
        started = api.post("/api/executions", json={"task": "overhand", "initial_state_from": "library_start"})
        assert started.status_code == 201, started.text
        execution_id = started.json()["id"]
    fake_replay(quiet_server.db_url, execution_id)  # the first candidate is simulated before the tab opens

    page = new_page(labeler="alice")
    missing: list[str] = []
    page.on("response", lambda response: missing.append(response.url) if response.status == 404 else None)
    page.goto(f"{quiet_server.url}/label?execution={execution_id}&step=0")
    expect(page.locator(f"body[data-replay='{TINY_SEGMENTS[0]}']")).to_have_count(1, timeout=30_000)
    src = page.locator("#viser-frame").get_attribute("src")
    assert src is not None and src.startswith(f"/viser/{execution_id}/") and "token" not in src
    # The page's slider plays candidate 1; so must the 3-D view, once its viser client has connected.
    deadline = time.monotonic() + 90
    while not any(p and p["segment"] == TINY_SEGMENTS[0] for p in _viewer_playing(quiet_server, execution_id)):
        assert time.monotonic() < deadline, f"the 3-D view never played the first replay: " \
                                            f"{_viewer_playing(quiet_server, execution_id)}"
        time.sleep(0.5)
    page.frame_locator("#viser-frame").locator("canvas").first.wait_for(timeout=30_000)
    screenshot(page, "first-replay-deep-link")  # for people: viser's panel starts minimized, no share button
    # /api/tasks exists now; the only 404s are plays and layer choices sent while the viser client was still
    # connecting.
    assert all(url.endswith(("/api/viewer/play", "/api/viewer/layers")) for url in missing), missing

    # The server restarts (without a token it signs views with a new secret): the page's 3-D view comes
    # back by itself, and plays the candidate chosen again.
    quiet_server.stop()
    quiet_server.start(timeout=120)
    deadline = time.monotonic() + 90
    while not _viewer_playing(quiet_server, execution_id):
        assert time.monotonic() < deadline, "the page's viser view did not come back after the restart"
        time.sleep(0.5)
    page.keyboard.press("1")
    deadline = time.monotonic() + 60
    while not any(p and p["segment"] == TINY_SEGMENTS[0] for p in _viewer_playing(quiet_server, execution_id)):
        assert time.monotonic() < deadline, f"no replay after restart: {_viewer_playing(quiet_server, execution_id)}"
        time.sleep(0.5)


@pytest.fixture(scope="module")
def token_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp = tmp_path_factory.mktemp("token")
    env = {"KNOTLAB_TOKEN": TOKEN, "KNOTLAB_LIBRARY_PATHS": f"overhand={tmp / 'absent.h5'}", "KNOTLAB_VISER": "0"}
    live = LiveServer(f"sqlite:///{tmp / 'token.db'}", tmp / "server.log", env=env)
    live.start()
    yield live
    live.stop()


def test_token_mode_pages(token_server: LiveServer, new_page: PageFactory) -> None:
    page = new_page()
    page.goto(f"{token_server.url}/dashboard")
    notice = page.locator("#auth-needed")
    expect(notice).to_be_visible()
    expect(notice).to_contain_text("#token=")
    expect(page.locator("#job-form")).to_be_hidden()  # not an empty job form

    page.goto(f"{token_server.url}/dashboard#token={TOKEN}")
    expect(page.locator("body[data-ready='1']")).to_have_count(1)
    expect(page.locator("#auth-needed")).to_have_count(0)
    expect(page.locator("#job-form")).to_be_visible()
    assert TOKEN not in page.url  # dropped from the address bar
    # Task choices from the server (GET /api/tasks): overhand has no library on this server.
    expect(page.locator("#export-libraries [data-task='overhand']")).to_contain_text("no library loaded")
    href = page.locator("#export-labels").get_attribute("href")
    assert href is not None and "token" not in href
    cookies = page.context.cookies()
    assert [c["name"] for c in cookies] == ["knotlab_session"] and TOKEN not in cookies[0]["value"]
    assert cookies[0]["httpOnly"] and cookies[0]["sameSite"] == "Strict"
    # A later visit with the cookie alone is let in.
    page.goto(f"{token_server.url}/label")
    expect(page.locator("body[data-ready='1']")).to_have_count(1)
    expect(page.locator("#auth-needed")).to_have_count(0)
    # A token typed as ?token= works too (another browser); its request line reaches the log redacted.
    other = new_page()
    other.goto(f"{token_server.url}/label?token={TOKEN}")
    expect(other.locator("body[data-ready='1']")).to_have_count(1)
    expect(other.locator("#auth-needed")).to_have_count(0)
    assert TOKEN not in other.url
    log = token_server.log()
    assert TOKEN not in log and "GET /label?token=[redacted] HTTP/1.1" in log, log[-2000:]


def test_the_server_down_line_clears_when_the_server_is_back(tmp_path: Path, new_page: PageFactory) -> None:
    env = {"KNOTLAB_LIBRARY_PATHS": f"overhand={tmp_path / 'absent.h5'}", "KNOTLAB_VISER": "0"}
    live = LiveServer(f"sqlite:///{tmp_path / 'down.db'}", tmp_path / "server.log", env=env)
    live.start()
    try:
        page = new_page()
        page.goto(f"{live.url}/dashboard")
        expect(page.locator("body[data-ready='1']")).to_have_count(1)
        live.stop()
        status = page.locator("#status")
        expect(status).to_contain_text("cannot be reached", timeout=30_000)  # the dashboard polls every 10 s
        live.start()  # same port
        expect(status).not_to_contain_text("cannot be reached", timeout=30_000)
        assert page.locator("body[data-server='down']").count() == 0
    finally:
        live.stop()


def test_model_scores_stay_on_live_rows_and_a_far_pick_is_shown(quiet_server: LiveServer,
                                                                 new_page: PageFactory) -> None:
    """The page against the real API, with the newest model's scores written into GET current's answers
    (no model is trained here) and one live candidate event (which, like the server's, has no scores)."""
    with quiet_server.api(labeler="alice") as api:
        assert api.post("/api/labelers", json={"name": "alice"}).status_code in (201, 409)
        execution_id = api.post("/api/executions", json={"task": "overhand",
                                                          "initial_state_from": "library_start"}).json()["id"]
        first = next(c for c in api.get(f"/api/executions/{execution_id}/current").json()["candidates"]
                     if c["rank"] == 0)

    def scored(route: Any) -> None:
        data = route.fetch().json()
        for c in data["candidates"]:
            c["q_value"] = 1.0 + 0.1 * c["rank"]
        far = [{**first, "id": 10_000 + r, "rank": r, "segment": f"far-seg{r:02d}", "registration_cost": 9.0 + r,
                "status": "pending", "q_value": 0.5, "model_pick": r == 23} for r in range(4, 30)]
        data["candidates"] += far
        route.fulfill(json=data)

    event = {**first, "status": "done", "knot_type": "unknot", "n_crossings": 0, "reaches_goal": False,
             "has_replay": False, "q_value": None, "model_pick": False}
    sent: list[int] = []

    def events(route: Any) -> None:
        body = "retry: 60000\n\n" + ("" if sent else f"event: candidate\ndata: {json.dumps(event)}\n\n")
        sent.append(1)
        route.fulfill(status=200, headers={"Content-Type": "text/event-stream"}, body=body)

    page = new_page(labeler="alice")
    page.route("**/api/viewer?*", lambda route: route.fulfill(json={"enabled": False}))  # the 2-D view is enough
    page.route(re.compile(r".*/api/executions/\d+/current$"), scored)
    page.route(re.compile(r".*/api/executions/\d+/events.*"), events)
    page.goto(f"{quiet_server.url}/label?execution={execution_id}")
    pick = page.locator('#candidates li[data-segment="far-seg23"]')
    expect(pick).to_contain_text("model's pick (rank 24 by cost)")  # listed though not simulated nor next by cost
    expect(page.locator("#candidate-summary")).to_contain_text("model's pick: far-seg23 (rank 24)")
    # The moment the live event has redrawn the row, its Q-value is still there (read in the same frame:
    # a later reload of GET current would put it back anyway).
    q_text = page.wait_for_function(f"""() => {{
        const li = document.querySelector('#candidates li[data-segment="{first['segment']}"]');
        return li && li.dataset.status === "done" ? (li.querySelector(".q")?.textContent ?? "none") : false;
    }}""", timeout=30_000).json_value()
    assert q_text == "Q 1.00"


def test_a_late_answer_does_not_restart_the_replay_being_scrubbed(quiet_server: LiveServer,
                                                                 new_page: PageFactory) -> None:
    """A GET current sent before a candidate finished can arrive after the stream said "done" (CI met this
    in the keyboard labeling test). The row stays finished, and the next answer saying "done" again does
    not start the replay the expert is scrubbing over from its first frame."""
    with quiet_server.api(labeler="alice") as api:
        assert api.post("/api/labelers", json={"name": "alice"}).status_code in (201, 409)
        execution_id = api.post("/api/executions", json={"task": "overhand",
                                                          "initial_state_from": "library_start"}).json()["id"]
    fake_replay(quiet_server.db_url, execution_id)  # 5 frames
    answers = {"stale": False, "stale_sent": 0, "fresh_sent": 0}

    def current(route: Any) -> None:
        data = route.fetch().json()
        if answers["stale"]:
            for c in data["candidates"]:
                if c["segment"] == TINY_SEGMENTS[0]:
                    c.update(status="running", has_replay=False)
        answers["stale_sent" if answers["stale"] else "fresh_sent"] += 1
        route.fulfill(json=data)

    def sent(key: str, more_than: int) -> None:
        deadline = time.monotonic() + 30
        while answers[key] <= more_than:
            assert time.monotonic() < deadline, f"no {key} answer in 30 s: {answers}"
            page.wait_for_timeout(200)

    page = new_page(labeler="alice")
    page.route("**/api/viewer?*", lambda route: route.fulfill(json={"enabled": False}))  # the 2-D view is enough
    page.route(re.compile(r".*/api/executions/\d+/current$"), current)
    # The stream ends at once and retries in a minute: the page polls GET current every few seconds.
    page.route(re.compile(r".*/api/executions/\d+/events.*"), lambda route: route.fulfill(
        status=200, headers={"Content-Type": "text/event-stream"}, body="retry: 60000\n\n"))
    page.goto(f"{quiet_server.url}/label?execution={execution_id}")
    expect(page.locator(f"body[data-replay='{TINY_SEGMENTS[0]}']")).to_have_count(1, timeout=30_000)
    page.keyboard.press("End")
    page.keyboard.press("ArrowLeft")
    scrub = page.locator("#scrub")
    expect(scrub).to_have_value("3")
    answers["stale"] = True
    sent("stale_sent", 0)
    row = page.locator(f'#candidates li[data-segment="{TINY_SEGMENTS[0]}"]')
    expect(row).to_have_attribute("data-status", "done")
    answers["stale"] = False
    sent("fresh_sent", answers["fresh_sent"])
    page.wait_for_timeout(1000)  # a restarted replay would have played to its last frame by now
    expect(scrub).to_have_value("3")
    expect(page.locator(f"body[data-replay='{TINY_SEGMENTS[0]}']")).to_have_count(1)
