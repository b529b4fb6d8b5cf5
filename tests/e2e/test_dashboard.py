"""The dashboard in a real browser, against the real job kinds and the tiny 4-segment library: label
counts of executions labelled on that library, a real ``train`` job started from the page with live
progress and then its model, a real ``evaluate`` of that model (chart, learning curve, paper table),
cancelling a job, the export link."""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect
from sqlalchemy import select
from sqlalchemy.orm import Session

from core.benchmark.tasks import get_task
from core.demos.library import read_library
from db.models import Execution, ExecutionSource, ExecutionStatus, Labeler, Library, Step
from db.session import create_db_engine, create_session_factory
from server.labeling.libraries import sha256_of
from tests.e2e.conftest import TINY_SEGMENTS, LiveServer, PageFactory, screenshot

JOB_TIMEOUT = 180_000  # ms: a job process imports numba/cvxpy and simulates on a shared 2-core machine


def add_tiny_execution(session: Session, library_path: Path, *, labeler: str, n_committed: int) -> Execution:
    """An execution labelled on the tiny library as an expert does: step k is the start state of
    segment k with action segment k; 3 actions tie the overhand (complete), fewer leave it in progress.
    The step after the last committed one is the uncommitted current step."""
    library = read_library(library_path)
    # The row the server made when it loaded the library (named as server.labeling.libraries names it).
    name = f"{library_path.stem}@{sha256_of(library_path)[:12]}"
    row = session.scalars(select(Library).where(Library.name == name)).one()
    labeler_row = session.scalars(select(Labeler).where(Labeler.name == labeler)).one()
    complete = n_committed == 3
    start = dt.datetime(2025, 1, 1, 12, tzinfo=dt.UTC)
    execution = Execution(task="overhand", seed=None, library_id=row.id,
                          initial_state=library[TINY_SEGMENTS[0]].rope_state_l13,
                          status=ExecutionStatus.COMPLETE if complete else ExecutionStatus.IN_PROGRESS,
                          source=ExecutionSource.HUMAN, step_limit=get_task("overhand").max_actions,
                          labeler_id=labeler_row.id, knot_type="overhand" if complete else None,
                          finished_at=start + dt.timedelta(minutes=n_committed) if complete else None)
    for k in range(n_committed + 1):
        segment = library[TINY_SEGMENTS[k]]
        step = Step(index=k, state=segment.rope_state_l13, cloud_xyz=segment.cloud_n3)
        if k < n_committed:
            step.action = TINY_SEGMENTS[k]
            step.result_is_knot = complete and k == n_committed - 1
            step.labeler_id = labeler_row.id
            step.committed_at = start + dt.timedelta(minutes=k)
        execution.steps.append(step)
    session.add(execution)
    session.commit()
    return execution


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, tiny_library_file: Path) -> Iterator[LiveServer]:
    """A server with the tiny library loaded for overhand; alice labelled one execution to the knot,
    bob has one in progress (2 of 3 actions)."""
    tmp: Path = tmp_path_factory.mktemp("dashboard")
    live = LiveServer(f"sqlite:///{tmp / 'dashboard.db'}", tmp / "server.log",
                      env={"KNOTLAB_LIBRARY_PATHS": f"overhand={tiny_library_file}"})
    live.start(timeout=120)
    try:
        with live.api() as api:
            for name in ("alice", "bob"):
                assert api.post("/api/labelers", json={"name": name}).status_code == 201
        engine = create_db_engine(live.db_url)
        with create_session_factory(engine)() as session:
            add_tiny_execution(session, tiny_library_file, labeler="alice", n_committed=3)
            add_tiny_execution(session, tiny_library_file, labeler="bob", n_committed=2)
        engine.dispose()
        yield live
    finally:
        live.stop()


def fill_job_form(page: Any, kind: str, **params: str) -> None:
    """Choose the job kind, then set its parameters' fields (selects by their option's text)."""
    page.select_option("#job-kind", kind)
    for name, value in params.items():
        field = page.locator(f"#param-{name}")
        if field.evaluate("(e) => e.tagName") == "SELECT":
            field.select_option(label=value)
        else:
            field.fill(value)


def test_label_counts_and_executions(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/dashboard")
    # overhand/alice: 3 actions, 1 complete; overhand/bob: 2 actions, 1 in progress.
    alice = page.locator('#labels-table tr[data-task="overhand"][data-labeler="alice"] td')
    expect(alice.nth(2)).to_have_text("3")
    expect(alice.nth(3)).to_have_text("1")
    bob = page.locator('#labels-table tr[data-task="overhand"][data-labeler="bob"] td')
    expect(bob.nth(2)).to_have_text("2")
    expect(bob.nth(4)).to_have_text("1")
    expect(page.locator("#labels-table tbody tr").last).to_contain_text("5")  # the total of committed actions
    expect(page.locator("#executions-table tbody tr")).to_have_count(2)
    resume = page.locator("#executions-table tbody a", has_text="resume")
    expect(resume).to_have_attribute("href", re.compile(r"/label\?execution=\d+"))
    assert page.errors == [] or all("Failed to load resource" in e for e in page.errors), page.errors


def test_throughput_and_agreement_per_labeller(server: LiveServer, new_page: PageFactory) -> None:
    """alice commits a minute apart (60 labels an hour, 60 s each), as does bob; both labelled the
    tiny library's start with its first segment: one shared state, the same action (their steps
    have no candidate rows: no outcome to compare)."""
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/dashboard")
    for name in ("alice", "bob"):
        row = page.locator(f'#labelers-table tr[data-labeler="{name}"]')
        expect(row.locator('td[data-col="per-hour"]')).to_have_text("60.0")
        expect(row.locator('td[data-col="median"]')).to_have_text("60.0")
    pair = page.locator('#agreement-table tr[data-task="overhand"][data-pair="alice|bob"]')
    expect(pair.locator("td").nth(2)).to_have_text("1")
    expect(pair.locator('td[data-col="action"]')).to_have_text("100% (1 of 1)")
    expect(pair.locator('td[data-col="outcome"]')).to_have_text("— (0 of 0)")
    expect(page.locator('#agreement-table tr[data-pair="all"]')).to_have_count(1)
    screenshot(page, "dashboard-labellers")


@pytest.mark.slow  # 40 s: a real train job, then a real evaluate job (the default suite's 15-minute budget)
def test_train_from_the_page_then_evaluate_the_model(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/dashboard")
    expect(page.locator("#job-kind option[value=train]")).to_have_count(1)
    page.select_option("#job-kind", "train")
    expect(page.locator("#param-C")).to_have_value("100")  # the form follows the kind's schema
    fill_job_form(page, "train", task="overhand", features="bias_cost", C="100", D="1")
    page.click("#job-submit")
    job_row = page.locator("#jobs-table tbody tr").first
    expect(job_row).to_have_attribute("data-kind", "train")
    expect(job_row).to_have_attribute("data-status", "running", timeout=JOB_TIMEOUT)
    expect(job_row.locator(".progress-cell .hint")).to_have_text(re.compile(r"\S"), timeout=JOB_TIMEOUT)
    screenshot(page, "dashboard-job-running")
    expect(job_row).to_have_attribute("data-status", "succeeded", timeout=JOB_TIMEOUT)
    expect(job_row.locator("progress")).to_have_attribute("value", "1")
    expect(job_row.locator(".progress-cell .hint")).to_contain_text("1 executions, 3 states")
    result = job_row.locator(".result-cell")
    expect(result).to_contain_text(re.compile(r"model_id=\d+"))
    model_id = re.search(r"model_id=(\d+)", result.text_content() or "").group(1)  # type: ignore[union-attr]
    # ... and the model in the models list, with the parameters it was trained with.
    model = page.locator(f'#models-table tbody tr[data-model="{model_id}"] td')
    expect(model.nth(2)).to_have_text("overhand", timeout=10_000)
    expect(model.nth(3)).to_have_text("bias_cost")
    expect(model.nth(4)).to_have_text("100")
    expect(model.nth(5)).to_have_text("1")
    expect(model.nth(7)).to_have_text("3")  # labelled steps

    # Evaluate that model on one freshly drawn state: a success bar, a learning-curve point, the paper table.
    fill_job_form(page, "evaluate", task="overhand", policy="reactive", model_id=model_id, states="seed:7", n="1",
                  workers="1")
    page.click("#job-submit")
    eval_row = page.locator("#jobs-table tbody tr").first
    expect(eval_row).to_have_attribute("data-kind", "evaluate")
    expect(eval_row).to_have_attribute("data-status", "succeeded", timeout=JOB_TIMEOUT)
    expect(eval_row.locator(".result-cell")).to_have_attribute("title", re.compile(f'"model_id":{model_id}\\b'))
    expect(page.locator("#success-chart svg rect.bar")).to_have_count(1, timeout=10_000)
    expect(page.locator("#learning-chart svg circle")).to_have_count(1)
    expect(page.locator("#paper-table tbody")).to_contain_text(re.compile(r"reactive.*\d+\.\d% \[\d+%, \d+%\] \(1\)"))
    page.locator("#h-results").scroll_into_view_if_needed()
    screenshot(page, "dashboard-results")
    assert page.errors == [] or all("Failed to load resource" in e for e in page.errors), page.errors


def test_cancel_a_job(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="bob")
    page.goto(f"{server.url}/dashboard")
    # The nearest-neighbour policy on 20 states, in this process: minutes, unless cancelled.
    fill_job_form(page, "evaluate", task="overhand", policy="nn", states="seed:11", n="20", workers="1")
    page.click("#job-submit")
    row = page.locator("#jobs-table tbody tr").first
    expect(row).to_have_attribute("data-kind", "evaluate")
    expect(row).to_have_attribute("data-status", "running", timeout=JOB_TIMEOUT)
    row.get_by_role("button", name="Cancel").click()
    expect(row).to_have_attribute("data-status", "cancelled", timeout=30_000)
    expect(row.get_by_role("button", name="Rerun")).to_be_visible()


def test_export_link_downloads_hdf5(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/dashboard")
    expect(page.locator("#export-task option[value=overhand]")).to_have_count(1)
    page.select_option("#export-task", "overhand")
    href = page.locator("#export-labels").get_attribute("href")
    assert href is not None and "task=overhand" in href and "reviewed" not in href  # default: every step
    page.select_option("#export-reviewed", "accepted")
    accepted = page.locator("#export-labels").get_attribute("href")
    assert accepted is not None and "task=overhand" in accepted and "reviewed=accepted" in accepted
    page.select_option("#export-reviewed", "all")
    response = httpx.get(href, timeout=30)
    assert response.status_code == 200 and response.content[:8] == b"\x89HDF\r\n\x1a\n"
