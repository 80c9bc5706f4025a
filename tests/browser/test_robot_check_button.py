"""The robot page's "Run on the robot" button in Debian's chromium against the real stack
(under the pages' CSP): the check runs on the streaming simulated robot sim-1, its phases
show as progress, and the new version (source robot) appears in the history."""

from __future__ import annotations

from tests.browser._stack import login


def test_run_on_the_robot_shows_progress_then_the_new_version(browser_ctx):
    base = browser_ctx["base"]
    strict = browser_ctx["ctx"].browser.new_context()
    strict.set_default_timeout(150_000)
    try:
        page = strict.new_page()
        messages: list[str] = []
        page.on("console", lambda m: messages.append(m.text))
        login(page, base, next_path="/robots/sim-1")
        page.wait_for_selector("#run-on-robot:not([disabled])")
        page.click("#run-on-robot")
        page.wait_for_selector("#run-progress:not([hidden])")
        page.wait_for_selector("#run-status:has-text('friction ramp')")
        page.wait_for_selector("#run-status:has-text('done: version 1')")
        row = page.locator("#check-history tbody tr[data-version='1']")
        assert row.locator("td").nth(2).inner_text() == "robot"
        assert "in dorsiflexion" in page.inner_text("#latest-friction")
        assert not [m for m in messages if "Content Security Policy" in m]
    finally:
        strict.close()
