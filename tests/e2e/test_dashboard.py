"""The dashboard in a real browser: label counts, a training job started from the page with live
progress and then its result (model, chart, paper table), cancelling a job, the export link."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import expect

from db.migrate import upgrade_to_head
from db.session import create_db_engine, create_session_factory
from tests.db.sample_data import populate
from tests.e2e.conftest import LiveServer, PageFactory, screenshot


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A server whose database already holds alice, bob and three labelled executions."""
    tmp: Path = tmp_path_factory.mktemp("dashboard")
    db_url = f"sqlite:///{tmp / 'dashboard.db'}"
    upgrade_to_head(db_url)
    engine = create_db_engine(db_url)
    with create_session_factory(engine)() as session:
        populate(session)
    engine.dispose()
    live = LiveServer(db_url, tmp / "server.log")
    live.start()
    yield live
    live.stop()


def test_label_counts_and_executions(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/dashboard")
    rows = page.locator("#labels-table tbody tr")
    # overhand/alice: 3 actions, 1 complete; overhand/bob: 2 actions, 1 in progress; figure_eight/bob: 4, 1 complete.
    expect(page.locator('#labels-table tr[data-task="overhand"][data-labeler="alice"] td').nth(2)).to_have_text("3")
    expect(page.locator('#labels-table tr[data-task="overhand"][data-labeler="bob"] td').nth(4)).to_have_text("1")
    expect(page.locator('#labels-table tr[data-task="figure_eight"][data-labeler="bob"] td').nth(2)).to_have_text("4")
    expect(rows.last).to_contain_text("9")  # the total of committed actions
    expect(page.locator("#executions-table tbody tr")).to_have_count(3)
    resume = page.locator("#executions-table tbody a", has_text="resume")
    expect(resume).to_have_attribute("href", re.compile(r"/label\?execution=\d+"))
    assert page.errors == [] or all("Failed to load resource" in e for e in page.errors), page.errors


def test_start_a_training_job_see_progress_then_result(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/dashboard")
    expect(page.locator("#job-kind option[value=e2e_train]")).to_have_count(1)
    page.select_option("#job-kind", "e2e_train")
    expect(page.locator("#param-C")).to_have_value("100")  # the form follows the kind's schema
    page.fill("#param-seconds", "4")
    page.fill("#param-C", "30")
    page.click("#job-submit")
    job_row = page.locator("#jobs-table tbody tr").first
    expect(job_row).to_have_attribute("data-kind", "e2e_train")
    # Live progress: the bar moves strictly between 0 and 1 while it runs.
    page.wait_for_function(
        "() => { const p = document.querySelector('#jobs-table tbody tr progress');"
        " return p && p.value > 0 && p.value < 1; }",
        timeout=20000,
    )
    expect(job_row).to_have_attribute("data-status", "running")
    screenshot(page, "dashboard-job-running")
    expect(job_row).to_have_attribute("data-status", "succeeded", timeout=30000)
    expect(job_row.locator("progress")).to_have_attribute("value", "1")
    # ... and then the result: a model with its parameters, the success chart, the paper table.
    expect(page.locator("#models-table tbody tr[data-model]")).to_have_count(1, timeout=10000)
    expect(page.locator("#models-table tbody tr[data-model] td").nth(4)).to_have_text("30")
    expect(page.locator("#success-chart svg rect.bar")).to_have_count(1)
    expect(page.locator("#learning-chart svg circle")).to_have_count(1)
    expect(page.locator("#paper-table tbody")).to_contain_text("70.0%")
    page.locator("#h-results").scroll_into_view_if_needed()
    screenshot(page, "dashboard-results")


def test_cancel_a_job(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="bob")
    page.goto(f"{server.url}/dashboard")
    page.select_option("#job-kind", "e2e_train")
    page.fill("#param-seconds", "30")
    page.click("#job-submit")
    row = page.locator("#jobs-table tbody tr").first
    expect(row).to_have_attribute("data-status", "running", timeout=20000)
    row.get_by_role("button", name="Cancel").click()
    expect(row).to_have_attribute("data-status", "cancelled", timeout=20000)
    expect(row.get_by_role("button", name="Rerun")).to_be_visible()


def test_export_link_downloads_hdf5(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/dashboard")
    expect(page.locator("#export-task option[value=overhand]")).to_have_count(1)
    page.select_option("#export-task", "overhand")
    href = page.locator("#export-labels").get_attribute("href")
    assert href is not None and "task=overhand" in href
    response = httpx.get(href, timeout=30)
    assert response.status_code == 200 and response.content[:8] == b"\x89HDF\r\n\x1a\n"
