"""Issue 20's remaining page defects in a real browser, against the real API and the tiny library: the
model's pick is offered for simulation by name (however far down it ranks by cost); steps are counted
from 1 where a labeller reads them (a failure mark on the label page, the review page); the dashboard's
job form offers the server's tasks, its learning curve's caption and axis name the same quantity, and
its charts are in view at 1400×900 without scrolling past the job form.

The simulation is real (one worker; nothing is simulated unless asked), the model is a real Q-model
row in the database."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from playwright.sync_api import expect
from sqlalchemy import select

from db.models import EvaluationRun, Execution, TrainedModel
from db.session import create_db_engine, create_session_factory
from tests.e2e.conftest import LiveServer, PageFactory, add_bias_cost_model, labeling_env, screenshot
from tests.e2e.test_dashboard import add_tiny_execution


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, tiny_library_file: Path) -> Iterator[LiveServer]:
    """The tiny library for overhand (none for figure_eight), no viser, nothing simulated unless asked."""
    tmp = tmp_path_factory.mktemp("page-defects")
    env = {**labeling_env(tiny_library_file), "KNOTLAB_VISER": "0", "KNOTLAB_AUTO_SIMULATE": "0",
           "KNOTLAB_PREPARE_AHEAD": "0", "KNOTLAB_SIM_WORKERS": "1"}
    live = LiveServer(f"sqlite:///{tmp / 'defects.db'}", tmp / "server.log", env=env)
    live.start(timeout=120)
    with live.api() as api:
        for name in ("alice", "bob"):
            assert api.post("/api/labelers", json={"name": name}).status_code == 201
    yield live
    live.stop()


def start(server: LiveServer) -> tuple[int, list[dict[str, Any]]]:
    """alice's new execution from the library start; its id and current candidates (by rank)."""
    with server.api(labeler="alice") as api:
        started = api.post("/api/executions", json={"task": "overhand", "initial_state_from": "library_start"})
        assert started.status_code == 201, started.text
        execution_id = started.json()["id"]
        return execution_id, sorted(api.get(f"/api/executions/{execution_id}/current").json()["candidates"],
                                    key=lambda c: c["rank"])


def add_model(server: LiveServer, library_path: Path, prefer: str) -> int:
    """A bias_cost Q-model of the loaded tiny library that prefers segment ``prefer`` at every state."""
    return add_bias_cost_model(server.db_url, library_path, {f"bias[{prefer}]": 5.0})


@pytest.mark.slow  # a model's first scores of a step: ~25 s cold (its registrations compile), ~4 s warm
def test_the_models_pick_far_down_by_cost_is_offered_for_simulation(
        server: LiveServer, new_page: PageFactory, tiny_library_file: Path) -> None:
    execution_id, candidates = start(server)
    last = candidates[-1]  # ranked last by registration cost: "simulate more" takes the cheapest first
    add_model(server, tiny_library_file, prefer=last["segment"])

    page = new_page(labeler="alice")
    page.goto(f"{server.url}/label?execution={execution_id}")
    rank = last["rank"] + 1
    expect(page.locator("#candidate-summary")).to_contain_text(f"model's pick: {last['segment']} (rank {rank})")
    offer = page.locator("#simulate-pick")
    expect(offer).to_be_visible()
    expect(offer).to_have_text(f"Simulate the model's pick: {last['segment']} (rank {rank})")
    with page.expect_request(lambda r: r.url.endswith(f"/api/executions/{execution_id}/steps/0/simulate")) as sent:
        offer.click()
    assert sent.value.post_data_json == {"segments": [last["segment"]]}
    # The server queued that one (the simulator runs it), nothing cheaper; the page shows it under way.
    row = page.locator(f'#candidates li[data-segment="{last["segment"]}"]')
    expect(row).to_have_attribute("data-status", re.compile("queued|running|done|error"))
    expect(offer).to_be_hidden()
    with server.api() as api:
        current = api.get(f"/api/executions/{execution_id}/current").json()
    now = {c["segment"]: c["status"] for c in current["candidates"]}
    assert now[last["segment"]] != "pending" and [s for s, v in now.items() if v != "pending"] == [last["segment"]], now
    screenshot(page, "label-model-pick-offer")


def test_a_failure_mark_names_its_step_counted_from_1(server: LiveServer, new_page: PageFactory) -> None:
    execution_id, _ = start(server)
    with server.api(labeler="alice") as api:
        marked = api.post(f"/api/executions/{execution_id}/failure", json={"step": 0})
        assert marked.status_code == 200, marked.text
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/label?execution={execution_id}")
    banner = page.locator("#knot-banner")
    expect(banner).to_contain_text("step 1 marked as a failure state by alice")
    expect(banner).not_to_contain_text("step 0")


def test_the_review_page_counts_steps_from_1(server: LiveServer, new_page: PageFactory,
                                             tiny_library_file: Path) -> None:
    engine = create_db_engine(server.db_url)
    try:
        with create_session_factory(engine)() as session:
            execution_id = add_tiny_execution(session, tiny_library_file, labeler="alice", n_committed=3).id
    finally:
        engine.dispose()
    page = new_page(labeler="bob")
    page.goto(f"{server.url}/review?execution={execution_id}&step=0")
    step = page.locator("#review-step")
    expect(step).to_have_attribute("data-step", "0")  # the API's index
    expect(page.locator("#step-title")).to_have_text(f"1 of execution #{execution_id} (overhand)")
    page.keyboard.press("a")
    expect(page.locator("#status")).to_contain_text(f"step 1 of #{execution_id}: accepted")


@pytest.fixture(scope="module")
def evaluated_model(server: LiveServer) -> None:
    """A model trained on 2 executions (5 steps), evaluated once: one learning-curve point."""
    with server.api() as api:
        n_executions = api.get("/api/executions").json()["total"]
    for _ in range(max(0, 2 - n_executions)):
        start(server)
    engine = create_db_engine(server.db_url)
    try:
        with create_session_factory(engine)() as session:
            ids = list(session.scalars(select(Execution.id).limit(2)))
            # No library: the label page's newest-model scores stay those of the model-pick test's model.
            model = TrainedModel(task="overhand", feature_set="bias_cost", C=100.0, D=1.0, weights=np.zeros(3),
                                 label_snapshot={"execution_ids": ids}, n_labelled_steps=5)
            session.add(EvaluationRun(policy="reactive", task="overhand", state_set="holdout", model=model,
                                      n_episodes=4, n_success=2, success_rate=0.5, wilson_low=0.15,
                                      wilson_high=0.85))
            session.commit()
    finally:
        engine.dispose()


def open_dashboard(server: LiveServer, new_page: PageFactory) -> Any:
    page = new_page(labeler="alice", width=1400, height=900)
    page.goto(f"{server.url}/dashboard")
    expect(page.locator("body[data-ready='1']")).to_have_count(1)
    return page


def test_the_job_forms_task_is_a_choice_of_the_servers_tasks(server: LiveServer, new_page: PageFactory) -> None:
    page = open_dashboard(server, new_page)
    page.select_option("#job-kind", "train")
    task = page.locator("#param-task")  # GET /api/tasks, not a free text field
    expect(task).to_have_js_property("tagName", "SELECT")
    assert task.locator("option").all_text_contents() == ["overhand", "figure_eight (no library loaded)"]
    assert task.locator("option").evaluate_all("(os) => os.map((o) => o.value)") == ["overhand", "figure_eight"]


@pytest.mark.usefixtures("evaluated_model")
def test_the_learning_curves_caption_and_axis_name_one_quantity(server: LiveServer, new_page: PageFactory) -> None:
    page = open_dashboard(server, new_page)
    axis = page.locator("#learning-chart svg text.axis-label").last  # (the first is the y axis)
    expect(axis).to_have_text("labelled executions")
    expect(page.locator("#learning-caption")).to_contain_text("the number of labelled executions it was trained on")
    expect(page.locator("#learning-chart svg circle title")).to_have_text(re.compile(r"after 2 labelled executions$"))


@pytest.mark.usefixtures("evaluated_model")
def test_the_charts_are_in_view_above_the_job_form(server: LiveServer, new_page: PageFactory) -> None:
    page = open_dashboard(server, new_page)
    expect(page.locator("#learning-chart svg circle")).to_have_count(1)
    form = page.locator("#job-form").bounding_box()
    assert form is not None
    for chart in ("#success-chart svg", "#learning-chart svg"):
        box = page.locator(chart).bounding_box()
        assert box is not None and box["y"] >= 0 and box["y"] + box["height"] <= 900 and box["y"] < form["y"], \
            (chart, box, form)
    screenshot(page, "dashboard-charts-in-view")
