"""The labeling page in a real browser, against the real simulator and a tiny 4-segment library:
an expert labels to the knot with the keyboard only, the viser view shows the rope, the labels land
in the database; undo and failure marking; two labelers at once."""

from __future__ import annotations

import io
import re
import time
from typing import Any

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect
from sqlalchemy import select

from db.models import Execution, FailureState, Step
from db.session import create_db_engine, create_session_factory
from tests.e2e.conftest import TINY_SEGMENTS, LiveServer, PageFactory, pending_requests, screenshot

# Real candidate simulations (about 5 s each on the shared 2-core machine): minutes in all, so the
# module runs with the slow tests (CI: pytest -m slow).
pytestmark = pytest.mark.slow

SIM_TIMEOUT = 90_000  # ms: candidate simulations on a shared 2-core machine
REPLAY_TIMEOUT = 30_000  # ms: a replay is one database read, slow on a loaded machine


def start_execution(page: Any, server: LiveServer) -> int:
    """Open the labeling page and start an overhand execution from the library's start (key n)."""
    page.goto(f"{server.url}/label")
    expect(page.locator("body[data-ready='1']")).to_have_count(1)
    page.select_option("#task", "overhand")
    page.select_option("#start-from", "library_start")
    page.evaluate("document.activeElement.blur()")  # shortcuts do not fire inside form fields
    page.keyboard.press("n")
    expect(page.locator("#execution-info")).to_be_visible()
    page.wait_for_url(re.compile(r"execution=\d+&step=0"))
    return int(page.locator("#execution-id").text_content())


def choose_by_keyboard(page: Any, segment: str) -> None:
    """Wait until ``segment`` is simulated, then select it with its number key."""
    item = page.locator(f'#candidates li[data-segment="{segment}"]')
    expect(item).to_have_attribute("data-status", "done", timeout=SIM_TIMEOUT)
    position = page.locator("#candidates li").evaluate_all(
        f"(items) => items.findIndex((li) => li.dataset.segment === {segment!r})"
    )
    assert 0 <= position < 9
    page.keyboard.press(str(position + 1))
    expect(item).to_have_attribute("aria-selected", "true")


def wait_step(page: Any, index: int, server: LiveServer) -> None:
    try:
        expect(page.locator("#step-counter")).to_have_attribute("data-step", str(index), timeout=90_000)
    except AssertionError as error:  # what the page said and waits for, where its keys went, what the server did
        focused = page.evaluate("document.activeElement ? document.activeElement.outerHTML.slice(0, 120) : null")
        said = page.evaluate("window.knotlabSaid ?? []")
        log = "\n".join(server.log().splitlines()[-60:])
        raise AssertionError(f"{error}\nstatus: {page.locator('#status').text_content()!r}\nsaid: {said}\n"
                             f"focused: {focused}\npage errors: {page.errors[-5:]}\n"
                             f"requests without an answer: {pending_requests(page)}\nserver log:\n{log}\n"
                             f"server threads:\n{server.thread_dump()}") from None


def expect_replay(page: Any, segment: str, server: LiveServer) -> None:
    """Wait until ``segment``'s replay is loaded: a database read, which on a loaded machine can take
    more than the default 5 s. On failure, say what the page showed and said."""
    try:
        expect(page.locator(f'body[data-replay="{segment}"]')).to_have_count(1, timeout=REPLAY_TIMEOUT)
    except AssertionError as error:
        said = page.evaluate("window.knotlabSaid ?? []")
        selected = page.locator("#candidates li[aria-selected=true]").get_attribute("data-segment")
        log = "\n".join(server.log().splitlines()[-40:])
        raise AssertionError(f"{error}\nframe label: {page.locator('#frame-label').text_content()!r}\n"
                             f"selected: {selected}\nsaid: {said}\npage errors: {page.errors[-5:]}\n"
                             f"requests without an answer: {pending_requests(page)}\nserver log:\n{log}") from None


def wait_answered(page: Any, held: list[Any], server: LiveServer) -> None:
    """Wait until a routed request's answer is in ``held``: the server's work (a database write that
    can wait for a simulation's) may take seconds on a loaded machine."""
    deadline = time.monotonic() + REPLAY_TIMEOUT / 1000
    while not held:
        if time.monotonic() > deadline:
            said = page.evaluate("window.knotlabSaid ?? []")
            log = "\n".join(server.log().splitlines()[-40:])
            raise AssertionError(f"no answer in {REPLAY_TIMEOUT / 1000:.0f} s\nsaid: {said}\n"
                                 f"requests without an answer: {pending_requests(page)}\nserver log:\n{log}")
        page.wait_for_timeout(100)  # route handlers run while the page waits


def steps_in_db(server: LiveServer, execution_id: int) -> list[Step]:
    engine = create_db_engine(server.db_url)
    try:
        with create_session_factory(engine)() as session:
            steps = list(session.scalars(select(Step).where(Step.execution_id == execution_id).order_by(Step.index)))
            for step in steps:
                _ = step.labeler  # load before the session closes
            return steps
    finally:
        engine.dispose()


def not_blank(png: bytes) -> bool:
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    colors = len(np.unique(pixels.reshape(-1, 3) // 8, axis=0))
    return float(pixels.std()) > 3.0 and colors > 20


def test_label_an_execution_to_the_knot_with_the_keyboard(labeling_server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    execution_id = start_execution(page, labeling_server)
    for index, segment in enumerate(TINY_SEGMENTS[:3]):
        wait_step(page, index, labeling_server)
        choose_by_keyboard(page, segment)
        expect_replay(page, segment, labeling_server)
        expect(page.locator("#frame-label")).to_contain_text("/")
        if index == 0:
            play = page.locator("#play")
            page.keyboard.press("End")  # scrubbing pauses
            expect(play).to_have_attribute("aria-pressed", "false")
            expect(page.locator("#scrub")).not_to_have_value("0")
            page.keyboard.press("Space")  # play again from the start ...
            expect(play).to_have_attribute("aria-pressed", "true")
            page.keyboard.press("Space")  # ... and pause
            expect(play).to_have_attribute("aria-pressed", "false")
            page.keyboard.press("Home")
            expect(page.locator("#scrub")).to_have_value("0")
            page.keyboard.press("ArrowRight")
            expect(page.locator("#scrub")).to_have_value("1")
            viewer = page.locator("#viser-frame, #replay-canvas").first
            expect(viewer).to_be_visible()
            if page.locator("#viser-frame").count():
                page.frame_locator("#viser-frame").locator("canvas").first.wait_for(timeout=30_000)
            page.wait_for_timeout(1500)  # a few rendered frames
            assert not_blank(viewer.screenshot()), "the viser view is blank"
            screenshot(page, "label-step0")
        if index == 2:  # it ties the knot: the pull test's verdict beside it, the pull after the action
            item = page.locator(f'#candidates li[data-segment="{segment}"]')
            expect(item.locator(".pull")).to_have_text("overhand — survives the pull")
            page.keyboard.press("End")
            expect(page.locator("#replay-part")).to_have_text("pull test")
            screenshot(page, "label-pull")
        page.keyboard.press("Shift+Enter" if index == 1 else "Enter")  # step 2 committed as unsure
    expect(page.locator("#knot-banner")).to_contain_text("Knot tied", timeout=30_000)
    expect(page.locator("#execution-status")).to_have_text("complete")
    screenshot(page, "label-knot")

    steps = steps_in_db(labeling_server, execution_id)
    assert [s.action for s in steps if s.action is not None] == TINY_SEGMENTS[:3]
    assert all(s.labeler is not None and s.labeler.name == "alice" for s in steps if s.action is not None)
    assert [s.result_is_knot for s in steps if s.action is not None] == [False, False, True]
    assert [s.unsure for s in steps if s.action is not None] == [False, True, False]

    # The next execution in the same page: its viser view is rebound, not reloaded.
    if page.locator("#viser-frame").count():
        src = page.locator("#viser-frame").get_attribute("src")
        page.keyboard.press("n")
        expect(page.locator("#execution-id")).not_to_have_text(str(execution_id))
        next_id = int(page.locator("#execution-id").text_content())
        deadline = time.monotonic() + 30
        while not any(c["execution_id"] == next_id for c in httpx.get(f"{labeling_server.url}/api/viewer/clients",
                                                                       timeout=10).json()):
            assert time.monotonic() < deadline, "the viser view was not bound to the next execution"
            time.sleep(0.1)
        assert page.locator("#viser-frame").get_attribute("src") == src


def test_undo_and_failure(labeling_server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="bob")
    execution_id = start_execution(page, labeling_server)
    choose_by_keyboard(page, TINY_SEGMENTS[0])
    page.keyboard.press("Enter")
    wait_step(page, 1, labeling_server)
    assert steps_in_db(labeling_server, execution_id)[0].action == TINY_SEGMENTS[0]
    page.keyboard.press("u")
    wait_step(page, 0, labeling_server)
    steps = steps_in_db(labeling_server, execution_id)
    assert len(steps) == 1 and steps[0].action is None
    # The failure mark's answer is held back: its stream event arrives first, and the page must
    # not show the result (and so invite the next key) while the action is still in flight.
    held: list[Any] = []
    page.route("**/failure", lambda route: held.append((route, route.fetch())))
    page.keyboard.press("f")
    wait_answered(page, held, labeling_server)
    page.wait_for_timeout(1000)  # the stream event (sent before the answer) and its reload take ~0.1 s
    assert len(held) == 1
    expect(page.locator("#execution-status")).to_have_text("in progress")
    route, answer = held[0]
    route.fulfill(response=answer)
    expect(page.locator("#execution-status")).to_have_text("failed")
    expect(page.locator("#knot-banner")).to_contain_text("failed")
    engine = create_db_engine(labeling_server.db_url)
    with create_session_factory(engine)() as session:
        failures = list(session.scalars(select(FailureState).where(FailureState.execution_id == execution_id)))
        assert len(failures) == 1
        assert session.get_one(Execution, execution_id).status == "failed"
    engine.dispose()
    page.keyboard.press("u")  # the failure mark is undone too: the execution reopens
    expect(page.locator("#execution-status")).to_have_text("in progress")
    # A deep link reopens the execution at its step, in a fresh page.
    again = new_page(labeler="bob")
    again.goto(f"{labeling_server.url}/label?execution={execution_id}&step=0")
    wait_step(again, 0, labeling_server)
    expect(again.locator("#execution-id")).to_have_text(str(execution_id))


def test_two_labelers_at_once(labeling_server: LiveServer, new_page: PageFactory) -> None:
    alice, bob = new_page(labeler="alice"), new_page(labeler="bob")
    ids = [start_execution(alice, labeling_server), start_execution(bob, labeling_server)]
    assert ids[0] != ids[1]
    for page in (alice, bob):
        choose_by_keyboard(page, TINY_SEGMENTS[0])
    alice.keyboard.press("Enter")
    wait_step(alice, 1, labeling_server)
    expect(bob.locator("#step-counter")).to_have_attribute("data-step", "0")  # bob's view did not move
    expect(bob.locator(f'#candidates li[data-segment="{TINY_SEGMENTS[0]}"]')).to_have_attribute("aria-selected", "true")
    bob.keyboard.press("Enter")
    wait_step(bob, 1, labeling_server)
    for execution_id, name in zip(ids, ("alice", "bob"), strict=True):
        steps = steps_in_db(labeling_server, execution_id)
        assert steps[0].action == TINY_SEGMENTS[0] and steps[0].labeler.name == name
        assert len(steps) == 2 and steps[1].action is None
    expect(alice.locator("#execution-id")).to_have_text(str(ids[0]))
    expect(bob.locator("#execution-id")).to_have_text(str(ids[1]))
