"""Issue 20 in a real browser on a cold server (nothing prepared, nothing simulated yet): while the
candidates simulate the page says per step what is queued / simulating / done and how long is left,
the 3-D view is never dark without a word, and the layer checkboxes under the view show and hide the
expert's layers in this page's viser view (and are remembered by the browser)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import LiveServer, PageFactory, labeling_env, screenshot
from tests.e2e.test_labeling import SIM_TIMEOUT, start_execution

pytestmark = pytest.mark.slow  # real candidate simulations from a cold start: a minute or more

LAYERS = ("current_cloud", "demo_cloud", "warped_cloud", "warped_paths")

# Everything the message over the 3-D view says, recorded in each page loaded as it changes.
RECORD_MESSAGES = """document.addEventListener("DOMContentLoaded", () => {
  window.viewerMessages = [];
  const message = document.getElementById("viewer-message");
  new MutationObserver(() => { if (!message.hidden) window.viewerMessages.push(message.textContent); })
    .observe(message, { childList: true, subtree: true, characterData: true, attributes: true });
});"""


@pytest.fixture(scope="module")
def cold_server(tmp_path_factory: pytest.TempPathFactory, tiny_library_file: Path) -> Iterator[LiveServer]:
    tmp = tmp_path_factory.mktemp("cold-start")
    env = {**labeling_env(tiny_library_file), "KNOTLAB_PREPARE_AHEAD": "0", "KNOTLAB_AUTO_SIMULATE": "4"}
    live = LiveServer(f"sqlite:///{tmp / 'cold.db'}", tmp / "server.log", env=env)
    live.start(timeout=120)
    with live.api() as api:
        assert api.post("/api/labelers", json={"name": "alice"}).status_code in (201, 409)
    yield live
    live.stop()


def server_layers(server: LiveServer, view_key: str) -> dict[str, bool]:
    with server.api() as api:
        answer = api.post("/api/viewer/layers", json={"view_key": view_key})
        assert answer.status_code == 200, answer.text
        return dict(answer.json()["visible"])


def page_layers(page: Any) -> dict[str, bool]:
    return dict(page.locator("#layers input[data-layer]").evaluate_all(
        "(boxes) => Object.fromEntries(boxes.map((b) => [b.dataset.layer, b.checked]))"))


def test_cold_start_progress_and_layer_toggles(cold_server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.add_init_script(RECORD_MESSAGES)
    start_execution(page, cold_server)

    # Per candidate and for the step: what is happening, and (once one is measured) the time left.
    progress = page.locator("#sim-progress")
    expect(progress).to_be_visible(timeout=30_000)
    expect(progress).to_have_text(re.compile(r"^\d of 4 done · .*(simulating|queued)"))
    expect(page.locator("#candidates li[data-status='running']").first).to_contain_text("simulating")
    expect(progress).to_have_text(re.compile(r"^[0-3] of 4 done · .*(about \d+ (s|min)|finishing)"),
                                  timeout=SIM_TIMEOUT)
    expect(page.locator("body[data-replay]")).to_have_count(1, timeout=SIM_TIMEOUT)  # the first replay plays
    expect(progress).to_be_hidden(timeout=SIM_TIMEOUT)  # all four simulated

    # The view said something until it showed the rope, then uncovered it.
    expect(page.locator("body[data-viewer='drawn']")).to_have_count(1, timeout=60_000)
    expect(page.locator("#viewer-message")).to_be_hidden()
    said = page.evaluate("window.viewerMessages")
    assert any("3-D view" in m or "start state" in m for m in said), said

    # The layer toggles: the page's choice is the view's, and each click changes it there.
    view_key = page.evaluate("sessionStorage.getItem('knotlab.view')")
    expect(page.locator("#layers")).to_be_visible()
    assert tuple(page_layers(page)) == LAYERS
    assert server_layers(cold_server, view_key) == page_layers(page)
    for label, layer in (("demo cloud", "demo_cloud"), ("warped demo cloud", "warped_cloud"),
                         ("warped gripper paths", "warped_paths")):
        wanted = not page_layers(page)[layer]
        page.get_by_label(label, exact=True).click()
        assert page_layers(page)[layer] == wanted
        for _ in range(50):
            if server_layers(cold_server, view_key)[layer] == wanted:
                break
            page.wait_for_timeout(100)
        assert server_layers(cold_server, view_key)[layer] == wanted, f"{layer} is not {wanted} in the view"
    screenshot(page, "viewer-layers")

    # Remembered by the browser: a reloaded page sets the same layers in its (new) view.
    chosen = page_layers(page)
    page.reload()
    expect(page.locator("body[data-viewer='drawn']")).to_have_count(1, timeout=60_000)
    assert page_layers(page) == chosen
    assert server_layers(cold_server, page.evaluate("sessionStorage.getItem('knotlab.view')")) == chosen
