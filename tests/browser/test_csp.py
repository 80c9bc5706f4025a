"""The CSP: every page of the real stack in chromium, with the security headers'
Content-Security-Policy in force, raises no CSP violation and no uncaught error (the 3D
view's frame included), and the login follows only a safe ``next``. The stack is the
module's own (tests/browser/conftest.py); the page here does not bypass the CSP."""

from __future__ import annotations

import time

import pytest

from tests.browser._stack import api_get, api_post, api_token, launch, login

LISTEN = """
window.__csp = [];
document.addEventListener("securitypolicyviolation", (e) => {
  window.__csp.push(`${e.violatedDirective} ${e.blockedURI} ${e.sourceFile}:${e.lineNumber} `
                    + location.pathname);
});
"""


def _violations(page) -> list[str]:
    out = []
    for frame in page.frames:
        try:
            out += frame.evaluate("window.__csp || []")
        except Exception:  # noqa: BLE001 - a frame navigating away
            pass
    return out


@pytest.mark.timeout(600)
def test_no_page_raises_a_csp_violation(stack):
    from playwright.sync_api import sync_playwright

    token = api_token(stack)
    # the demo subject recorded on the simulated robot: a session page and a subject page
    # with data (the simulated stack starts no session of its own)
    subject = api_get(stack, "/subjects", token)[0]
    code, session = api_post(stack, "/sessions", token, {
        "subject_id": subject["id"], "robot_id": "sim-1", "estimator": "kalman"})
    assert code == 201, session
    deadline = time.monotonic() + 60
    while (api_get(stack, f"/sessions/{session['id']}", token)["n_samples"] == 0
           and time.monotonic() < deadline):
        time.sleep(0.5)
    pages = ["/live/sim-1", "/sessions", "/subjects", "/account", "/docs",
             f"/sessions/{session['id']}", f"/subjects/{subject['id']}"]
    with sync_playwright() as p:
        browser = launch(p)
        ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
        ctx.set_default_timeout(60_000)
        ctx.add_init_script(LISTEN)
        console: list[str] = []
        page = ctx.new_page()
        page.on("console", lambda m: console.append(m.text)
                if "Content Security Policy" in m.text else None)
        errors: list[str] = []                    # uncaught, in the page or its 3D frame
        page.on("pageerror", lambda e: errors.append(f"{page.url}: {e}"))
        page.goto(f"{stack}/login")
        csp = page.evaluate("fetch('/login').then(r => r.headers.get("
                            "'content-security-policy'))")
        assert "script-src 'self';" in csp and "unsafe-inline" not in csp
        login(page, stack, next_path="/live/sim-1")
        seen = {}
        for path in pages:
            page.goto(stack + path)
            page.wait_for_load_state("load")      # the 3D view's frame included
            page.wait_for_timeout(1500)           # the live plots and the 3D frame start
            seen[path] = _violations(page)
        assert all(not v for v in seen.values()), {k: v for k, v in seen.items() if v}
        assert not console, console
        assert not errors, errors
        # a hostile next is not followed (no open redirect, in the real page)
        page.goto(f"{stack}/login?next=%2F%5Cevil.example%2Fx")
        page.fill("#username", "admin")
        from tests.browser._stack import PASSWORD
        page.fill("#password", PASSWORD)
        page.click("#login-button")
        page.wait_for_url(lambda url: "/login" not in url)
        assert page.url.startswith(stack + "/") and "evil" not in page.url
        ctx.close()
        browser.close()
