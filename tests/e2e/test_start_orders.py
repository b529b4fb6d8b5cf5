"""The label page's start order in a real browser, against the real simulator and the tiny library:
alice labels a start, bob chooses "agreement" and is given that start (the page says whose), labels
it, and the dashboard shows their agreement; with a model in the database, "least sure first" starts
from the pool's start with the smallest Q-margin."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from playwright.sync_api import expect

from db.models import Execution
from db.session import create_db_engine, create_session_factory
from tests.e2e.conftest import TINY_SEGMENTS, LiveServer, PageFactory, add_bias_cost_model, screenshot
from tests.e2e.test_labeling import choose_by_keyboard, start_execution, wait_step

pytestmark = pytest.mark.slow  # real candidate simulations: minutes on the shared machine
START_TIMEOUT = 120_000  # ms


def start_with_order(page: Any, server: LiveServer, order: str, *, start_from: str = "") -> Any:
    """Open the label page, choose the order and start (the Start button); the start's response."""
    page.goto(f"{server.url}/label")
    expect(page.locator("body[data-ready='1']")).to_have_count(1)
    page.select_option("#task", "overhand")
    page.select_option("#start-from", start_from)
    page.select_option("#start-order", order)
    # An active start perturbs its pool in the simulation workers, after the simulations they are running.
    with page.expect_response(lambda r: r.url.endswith("/api/executions") and r.request.method == "POST",
                              timeout=START_TIMEOUT) as started:
        page.click("#start")
    expect(page.locator("#execution-info")).to_be_visible()
    page.wait_for_url(re.compile(r"execution=\d+&step=0"))
    assert started.value.status == 201, started.value.text()
    return started.value.json()


def executions(server: LiveServer, *ids: int) -> list[Execution]:
    engine = create_db_engine(server.db_url)
    try:
        with create_session_factory(engine)() as session:
            rows = [session.get_one(Execution, i) for i in ids]
            session.expunge_all()
            return rows
    finally:
        engine.dispose()


def test_bob_labels_the_start_alice_labelled_and_the_dashboard_shows_their_agreement(
        labeling_server: LiveServer, new_page: PageFactory) -> None:
    alice = new_page(labeler="alice")
    alices = start_execution(alice, labeling_server)
    choose_by_keyboard(alice, TINY_SEGMENTS[0])
    alice.keyboard.press("Enter")
    wait_step(alice, 1, labeling_server)

    bob = new_page(labeler="bob")
    started = start_with_order(bob, labeling_server, "agreement")
    bobs = started["id"]
    expect(bob.locator("#start-offer")).to_have_text(
        f"agreement: a start state alice labelled (execution #{alices}); label it your way")
    a, b = executions(labeling_server, alices, bobs)
    assert a.start_digest == b.start_digest and np.array_equal(a.initial_state, b.initial_state)
    choose_by_keyboard(bob, TINY_SEGMENTS[0])
    bob.keyboard.press("Enter")
    wait_step(bob, 1, labeling_server)
    screenshot(bob, "label-agreement")

    bob.goto(f"{labeling_server.url}/dashboard")
    pair = bob.locator('#agreement-table tr[data-task="overhand"][data-pair="alice|bob"]')
    expect(pair.locator('td[data-col="action"]')).to_have_text("100% (1 of 1)")
    expect(pair.locator('td[data-col="outcome"]')).to_have_text("100% (1 of 1)")

    again = new_page(labeler="bob")  # nothing else is waiting for bob: the page says why
    again.goto(f"{labeling_server.url}/label")
    expect(again.locator("body[data-ready='1']")).to_have_count(1)
    again.select_option("#start-order", "agreement")
    again.click("#start")
    expect(again.locator("#status")).to_contain_text("is waiting for bob")


def add_model(server: LiveServer, library_path: Path) -> int:
    """A bias_cost model whose margin between its two best actions depends on the state."""
    return add_bias_cost_model(server.db_url, library_path,
                               {f"cost[{segment}]": -(1.0 + 0.7 * k) for k, segment in enumerate(TINY_SEGMENTS)})


def test_least_sure_first_starts_where_the_model_is_least_sure(
        labeling_server: LiveServer, new_page: PageFactory, tiny_library_file: Path) -> None:
    model_id = add_model(labeling_server, tiny_library_file)
    page = new_page(labeler="alice")
    started = start_with_order(page, labeling_server, "active", start_from="perturbed")
    offer = started["start_offer"]
    margins = {p["seed"]: p["q_margin"] for p in offer["pool"]}
    assert offer["model_id"] == model_id and len(margins) == 8 and len(set(margins.values())) > 1
    least = min(margins, key=margins.__getitem__)
    assert started["seed"] == least
    expect(page.locator("#start-offer")).to_contain_text(
        f"least sure of 8 starts for model #{model_id}: Q-margin {margins[least]:.3f}")
    # the page shows the same model's Q-values, its pick among them
    expect(page.locator("#candidates li .q")).to_have_count(len(TINY_SEGMENTS))
    screenshot(page, "label-active")
