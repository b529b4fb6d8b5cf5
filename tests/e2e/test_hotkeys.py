"""Configurable shortcuts in a real browser (issue 20): a labeller rebinds a key in the shortcuts
dialog, the page answers the new key and no longer the old one, the page's lists and buttons show it,
the choice survives a reload, a key another action holds is refused, and "Reset to defaults" undoes it."""

from __future__ import annotations

from playwright.sync_api import expect

from tests.e2e.conftest import LiveServer, PageFactory


def _rebind(page: object, action: str, key: str) -> None:
    page.click(f"[data-rebind={action}]")  # type: ignore[attr-defined]
    page.keyboard.press(key)  # type: ignore[attr-defined]


def test_a_rebound_shortcut_replaces_the_old_key_and_survives_a_reload(server: LiveServer,
                                                                        new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/label")
    page.wait_for_selector("body[data-ready='1']")
    page.evaluate("document.activeElement.blur()")
    page.keyboard.press("?")
    expect(page.locator("#help")).to_be_visible()

    _rebind(page, "failure", "s")  # s is "skip": refused, nothing changes
    expect(page.locator("#help [role=status]")).to_contain_text("already “skip this execution”")
    expect(page.locator("#help [data-action=failure]")).to_have_text("f")

    _rebind(page, "help", "h")
    expect(page.locator("#help [data-action=help]")).to_have_text("h")
    _rebind(page, "failure", "Shift+X")  # a printable key's Shift form is its own key: "X"
    expect(page.locator("#failure kbd")).to_have_text("X")
    page.keyboard.press("h")  # the new key closes the dialog
    expect(page.locator("#help")).to_be_hidden()

    page.reload()
    page.wait_for_selector("body[data-ready='1']")
    page.evaluate("document.activeElement.blur()")
    expect(page.locator("#shortcut-list")).to_contain_text("shortcuts (and changing them)")
    expect(page.locator("#help-button")).to_have_attribute("aria-keyshortcuts", "h")
    expect(page.locator("#failure")).to_have_attribute("aria-keyshortcuts", "X")
    page.keyboard.press("?")  # the old key does nothing now
    expect(page.locator("#help")).to_be_hidden()
    page.keyboard.press("h")
    expect(page.locator("#help")).to_be_visible()

    page.click("#keys-reset")
    expect(page.locator("#help [data-action=help]")).to_have_text("?")
    page.keyboard.press("?")
    expect(page.locator("#help")).to_be_hidden()
    assert all("Failed to load resource" in e for e in page.errors), page.errors  # no script error


def test_the_review_page_keys_can_be_rebound_too(server: LiveServer, new_page: PageFactory) -> None:
    page = new_page(labeler="alice")
    page.goto(f"{server.url}/review")
    page.wait_for_selector("body[data-ready='1']")
    expect(page.locator("#accept")).to_have_attribute("aria-keyshortcuts", "a")
    page.click("#help-button")
    _rebind(page, "accept", "y")
    expect(page.locator("#accept kbd")).to_have_text("y")
    expect(page.locator("#shortcut-list")).to_contain_text("accept the committed step")
    page.keyboard.press("Escape")
    page.reload()
    page.wait_for_selector("body[data-ready='1']")
    expect(page.locator("#accept")).to_have_attribute("aria-keyshortcuts", "y")
    assert all("Failed to load resource" in e for e in page.errors), page.errors  # no script error
