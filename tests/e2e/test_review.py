"""The review page in a real browser: alice's committed steps (rows as the labeling page leaves them,
with simulated candidates; step 0's committed action with a replay, played on the page) are reviewed by
bob from the keyboard, a rejection with its reason, an
acceptance; the database holds both, the export with reviewed=accepted leaves the run out, and the
dashboard counts them."""

from __future__ import annotations

import io
from collections.abc import Iterator

import h5py
import numpy as np
import pytest
from playwright.sync_api import expect
from sqlalchemy import select

from db.models import ExecutionStatus, Labeler, Library, Step, StepReview
from db.session import create_db_engine, create_session_factory
from tests.db.sample_data import SEGMENTS, add_execution
from tests.e2e.conftest import LiveServer, PageFactory, screenshot
from tests.e2e.test_labeling import REPLAY_TIMEOUT


@pytest.fixture(scope="module")
def alices_execution(server: LiveServer) -> Iterator[int]:
    """alice's complete overhand execution (3 committed steps, 4 candidates each); bob registered."""
    with server.api() as api:
        for name in ("alice", "bob"):
            assert api.post("/api/labelers", json={"name": name}).status_code == 201
    engine = create_db_engine(server.db_url)
    try:
        with create_session_factory(engine)() as session:
            alice = session.scalars(select(Labeler).where(Labeler.name == "alice")).one()
            library = Library(name="overhand-review", task="overhand", path="unused.h5", sha256="0" * 64,
                              n_segments=len(SEGMENTS), segment_names=SEGMENTS)
            rng = np.random.default_rng(5)
            execution = add_execution(session, rng, task="overhand", labeler=alice,
                                      library=library, n_steps=3, status=ExecutionStatus.COMPLETE, seed=7)
            committed = execution.steps[0].candidates[0]  # a replay of step 0's committed action, 12 frames
            committed.replay_rope = rng.uniform(-0.3, 0.3, size=(12, 20, 3))
            committed.replay_grippers = np.tile(np.eye(4), (12, 2, 1, 1))
            committed.replay_opening = np.full((12, 2), 0.02)
            committed.replay_time = np.arange(12) / 15.0
            session.commit()
            yield execution.id
    finally:
        engine.dispose()


def _reviews(server: LiveServer) -> list[tuple[int, str, str, str | None]]:
    engine = create_db_engine(server.db_url)
    try:
        with create_session_factory(engine)() as session:
            rows = session.execute(select(Step.index, Labeler.name, StepReview.verdict, StepReview.reason)
                                   .join(Step, StepReview.step_id == Step.id)
                                   .join(Labeler, StepReview.reviewer_id == Labeler.id).order_by(Step.index))
            return [(index, name, verdict.value, reason) for index, name, verdict, reason in rows]
    finally:
        engine.dispose()


def _exported_steps(server: LiveServer, reviewed: str) -> dict[str, str]:
    with server.api() as api:
        response = api.get("/api/exports/labels.h5", params={"reviewed": reviewed})
    assert response.status_code == 200, response.text
    with h5py.File(io.BytesIO(response.content), "r") as h5:
        return {name: str(h5[name].attrs["review"]) for name in h5 if not name.startswith("f")}


def test_bob_rejects_alices_step_with_a_reason_and_the_accepted_export_leaves_it_out(
        server: LiveServer, new_page: PageFactory, alices_execution: int) -> None:
    execution_id = alices_execution
    page = new_page(labeler="bob")
    page.goto(f"{server.url}/review")
    expect(page.locator("body[data-ready='1']")).to_have_count(1)
    step = page.locator("#review-step")
    expect(step).to_have_attribute("data-execution", str(execution_id))
    expect(step).to_have_attribute("data-step", "0")
    expect(page.locator("#queue-summary")).to_have_text("3 unreviewed steps of others")
    committed = page.locator("#review-candidates li[data-committed='1']")
    expect(committed).to_have_count(1)
    expect(committed).to_have_attribute("data-segment", SEGMENTS[0])  # add_execution commits rank 0
    expect(page.locator("#review-candidates li[data-kind='misgrasp']")).to_have_count(1)  # rank 1's outcome
    # the committed action plays
    expect(page.locator(f"body[data-replay='{SEGMENTS[0]}']")).to_have_count(1, timeout=REPLAY_TIMEOUT)
    expect(page.locator("#frame-label")).to_contain_text("/12")

    page.keyboard.press("x")
    expect(page.locator("#reason")).to_be_focused()
    page.keyboard.type("grasps the wrong end; rank 2 untested")
    page.keyboard.press("Enter")
    expect(step).to_have_attribute("data-step", "1")  # the queue moves on
    expect(page.locator("#queue-summary")).to_have_text("2 unreviewed steps of others")
    screenshot(page, "review-queue")
    page.keyboard.press("a")
    expect(step).to_have_attribute("data-step", "2")
    assert _reviews(server) == [(0, "bob", "rejected", "grasps the wrong end; rank 2 untested"),
                                (1, "bob", "accepted", None)]

    # The run is cut at its rejected first step: nothing of it is left in an accepted-only export.
    assert _exported_steps(server, "accepted") == {}
    assert _exported_steps(server, "all") == {f"{execution_id}-00": "rejected", f"{execution_id}-01": "accepted",
                                              f"{execution_id}-02": ""}

    # alice's own steps are not in her queue; the dashboard counts the reviews.
    alices = new_page(labeler="alice")
    alices.goto(f"{server.url}/review")
    expect(alices.locator("#queue-empty")).to_contain_text("Nothing to review")
    alices.goto(f"{server.url}/dashboard")
    row = alices.locator("#reviews-table tr[data-task='overhand']")
    expect(row.locator("[data-count='accepted']")).to_have_text("1")
    expect(row.locator("[data-count='rejected']")).to_have_text("1")
    expect(row.locator("[data-count='unreviewed']")).to_have_text("1")
    for p in (page, alices):  # (chromium's own favicon request is a "Failed to load resource")
        assert all("Failed to load resource" in e for e in p.errors), p.errors
    expect(page.locator("#status[data-kind='error']")).to_have_count(0)
