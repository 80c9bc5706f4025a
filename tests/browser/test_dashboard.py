"""The dashboard in Debian's chromium against the real stack with a simulated robot:
login, the live monitor (plots move, recording, phases stored), the 3D view through the
proxy, session review (zoom, CSV export), the subject's progress, the expired-session
banner, and no request to any other host. Screenshots go to test-artifacts/.

The tests run in file order and share one browser context and one stack. They wait on
conditions (page state, sample time, stored rows) with generous timeouts, never for a
fixed time, so a slow shared machine makes them slower, not red.
"""

from __future__ import annotations

import csv
import io
import re
import time
from pathlib import Path

import pytest

from tests.browser._stack import ARTIFACTS, api_get, api_token, login

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

STATE: dict = {}
#: how long any one condition may take on a loaded machine (it is met in well under 1 s
#: on an idle one)
WAIT_S = 60.0


def _wait(page, expr: str, timeout_s: float = WAIT_S):
    # poll on a timer, not on animation frames: a busy renderer delays those
    page.wait_for_function(expr, timeout=timeout_s * 1000, polling=100)
    return page.evaluate(expr)


def _check_metrics_header_and_sign_convention(page) -> None:
    """The live and review pages label e and the sign convention the same way."""
    # e is the thesis's RMS comparison with the robot's torque, not accuracy: RMSE first
    heads = page.evaluate(
        "[...document.querySelectorAll('#metrics th')].map(h => [h.textContent, h.title])")
    names = [h[0] for h in heads]
    e_col = names.index("e (eq. 5.1, RMS vs robot torque) (%)")
    assert names.index("RMSE (N·m)") < e_col and "not an accuracy measure" in heads[e_col][1]
    # the sign convention of docs/design.md right under the angle plot
    assert page.evaluate(
        "document.querySelector('#plots > .plot:first-child + .sign-convention').textContent") == (
        "θ > 0: dorsiflexion; torques positive in the same sense")


def _sample_time_passes(page, seconds: float) -> None:
    """Wait until the robot's sample time (what phase marks use) moves ``seconds`` on."""
    now = "(window.__talus.state && window.__talus.state.last_t_s)"
    t = _wait(page, now)
    _wait(page, f"{now} >= {t + seconds}")


def _until(fn, timeout_s: float = WAIT_S, what: str = "condition"):
    """Poll ``fn()`` until it returns something truthy; return it."""
    deadline = time.monotonic() + timeout_s
    while True:
        out = fn()
        if out:
            return out
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.2)


def _shot(page, name: str) -> None:
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def test_unauthenticated_browser_is_sent_to_login(browser_ctx):
    page = browser_ctx["ctx"].new_page()
    page.goto(browser_ctx["base"] + "/live/sim-1")
    assert "/login?next=" in page.url
    page.fill("#username", "admin")
    page.fill("#password", "wrong-password")
    page.click("#login-button")
    page.wait_for_selector("#notice:not([hidden])", timeout=WAIT_S * 1000)
    assert "Wrong user name or password" in page.inner_text("#notice")
    _shot(page, "login")
    page.close()


def test_live_monitor_plots_move(browser_ctx):
    base = browser_ctx["base"]
    page = browser_ctx["ctx"].new_page()
    sockets: list = []
    page.on("websocket", lambda ws: sockets.append(ws))
    login(page, base, next_path="/live/sim-1")
    STATE["page"], STATE["sockets"] = page, sockets
    _wait(page, "window.__talus && window.__talus.draws > 5 && window.__talus.lastT > 0")
    t_a = page.evaluate("window.__talus.lastT")
    angle_a = page.inner_text("#r-angle")
    t_b = _wait(page, f"window.__talus.lastT > {t_a + 0.5} && window.__talus.lastT")
    assert t_b - t_a > 0.5
    # four plots, each with data over the last seconds
    n = page.evaluate("document.querySelectorAll('#plots .uplot').length")
    assert n == 4
    _check_metrics_header_and_sign_convention(page)
    st = page.evaluate("window.__talus.state")
    assert st["rate_hz"] > 1000 and st["alive"]
    assert "Live" in page.inner_text("#conn")
    assert angle_a != "—"
    live_ws = [ws.url for ws in sockets if "/ws/live/sim-1" in ws.url]
    assert live_ws and live_ws[0].startswith(base.replace("http", "ws"))


def test_live_stream_reconnects(browser_ctx):
    page = STATE["page"]
    frames = page.evaluate("window.__talus.frames")
    page.evaluate("window.__talusSocket().close()")
    _wait(page, "document.getElementById('conn').textContent.includes('Reconnecting')")
    _wait(page, "window.__talus.connected === true")
    _wait(page, f"window.__talus.frames > {frames + 20}")
    assert "Live" in page.inner_text("#conn")
    # the state panel redraws at 4 Hz and the worker reports once a second
    _wait(page, "document.getElementById('s-worker').textContent.includes('Estimator')")


def test_recording_and_phases_are_stored(browser_ctx):
    page = STATE["page"]
    page.select_option("#subject", label="SIM-01")
    page.fill("#kv", "30")
    page.click("#start")
    _wait(page, "window.__talus.session && window.__talus.session.id")
    sid = page.evaluate("window.__talus.session.id")
    assert "Recording session" in page.inner_text("#rec-state")
    _sample_time_passes(page, 1.0)
    page.click("button[data-phase=passive]")
    _wait(page, "window.__talus.state.phases.length >= 1")   # stored before the next mark
    _sample_time_passes(page, 2.0)
    page.click("button[data-phase=active-1]")
    _wait(page, "window.__talus.state.phases.length >= 2")
    _sample_time_passes(page, 1.5)
    _shot(page, "live-monitor")
    token = api_token(browser_ctx["base"])
    detail = api_get(browser_ctx["base"], f"/sessions/{sid}", token)
    # the simulated robot takes commands: its phases are stored from its
    # controller, so the protocol's phase in force at the start may come first
    modes = [(p["mode"], p["k_v"]) for p in detail["phases"]]
    assert modes[-2:] == [("passive", 30.0), ("active-1", 30.0)], modes
    assert detail["phases"][-2]["t_end_s"] == pytest.approx(detail["phases"][-1]["t_start_s"])
    assert "active-1 (current)" in page.inner_text("#metrics tbody")
    assert page.evaluate("document.querySelectorAll('button.phase.current').length") == 1
    page.click("#stop")
    _wait(page, "document.querySelector('#rec-state').textContent === 'Not recording'")
    # a stopped recording has no current phase: neither in the table nor on the buttons
    _wait(page, "!document.querySelector('#metrics tbody').textContent.includes('(current)')")
    assert "passive" in page.inner_text("#metrics tbody")
    assert page.evaluate("document.querySelectorAll('button.phase.current, "
                         "#metrics tr.current').length") == 0
    # samples still in flight when the session stops are stored for a few seconds more
    detail = _until(lambda: (d := api_get(browser_ctx["base"], f"/sessions/{sid}", token))
                    ["n_samples"] > 4000 and d, what="the session's stored samples")
    assert detail["status"] == "completed" and detail["n_samples"] > 4000
    STATE["sid"] = sid


def _worker_zenoh_config() -> str:
    """The stack's worker's Zenoh config: only a worker's identity may publish alerts."""
    log = (ARTIFACTS / "stack.log").read_text()
    return str(Path(re.search(r"data in (\S+);", log).group(1)) / "zenoh" / "worker.json5")


def test_safety_alert_banner(browser_ctx):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    from server.live import wire
    from server.live.transport import zenoh_config

    page = STATE["page"]
    # (a loaded machine may already have raised a "stalled" alert: acknowledge it first)
    if page.locator("#alert-banner").is_visible():
        page.click("#alert-ack")
    session = zenoh_config.open_session("client", config_file=_worker_zenoh_config())
    try:
        key = wire.key(wire.ALERTS_KEY, "sim-1")

        def publish_until(message: bytes, js: str) -> None:
            # a fresh Zenoh client may drop its first puts until it learns who listens
            deadline = time.monotonic() + WAIT_S
            while time.monotonic() < deadline:
                session.put(key, message)
                try:
                    page.wait_for_function(js, timeout=2000, polling=100)
                    return
                except PlaywrightTimeout:
                    continue
            raise AssertionError(f"the page never showed: {js}")

        publish_until(wire.alert_message("sim-1", "rom_dorsiflexion", "raised", 1, 10.0,
                                         0.46, 0.436, "rad"),
                      "document.getElementById('alert-text').textContent"
                      ".includes('dorsiflexion limit')")
        assert page.locator("#alert-banner").is_visible()
        text = page.inner_text("#alert-banner")
        # in words, not the alert's kind; a high-priority banner
        assert "Ankle angle past the dorsiflexion limit" in text and "25" in text
        assert "rom_dorsiflexion" not in text and "rom dorsiflexion" not in text
        assert "high" in page.get_attribute("#alert-banner", "class")
        assert page.title().startswith("⚠ ALERT")
        _shot(page, "live-alert")
        publish_until(wire.alert_message("sim-1", "rom_dorsiflexion", "cleared", 2, 11.0,
                                         0.40, 0.436, "rad"),
                      "document.getElementById('alert-text').textContent"
                      ".includes('cleared at')")
        assert page.locator("#alert-banner").is_visible()      # latched until acknowledged
        page.click("#alert-ack")
        assert page.locator("#alert-banner").is_hidden() or "dorsiflexion" not in \
            page.inner_text("#alert-banner")
        # acknowledged alerts stay listed
        log = page.inner_text("#alert-log")
        assert "dorsiflexion" in log and "acknowledged" in log
    finally:
        session.close()


def test_3d_view_connects_through_the_proxy(browser_ctx):
    page = STATE["page"]
    base = browser_ctx["base"]
    if page.locator("#viewer").count() == 0:
        # headless chromium draws WebGL in software: the live page pauses the 3D view
        assert "without a graphics processor" in page.inner_text("#view3d")
        page.click("#toggle-3d")
    frame = page.frame_locator("#viewer")
    frame.locator("canvas").first.wait_for(timeout=2 * WAIT_S * 1000)
    viewer_ws = _until(lambda: [ws for ws in STATE["sockets"]
                                if "/viewer/live/sim-1" in ws.url],
                       what="the 3D view's WebSocket through /viewer/live/sim-1")
    assert viewer_ws[0].url == base.replace("http", "ws") + "/viewer/live/sim-1"
    assert not viewer_ws[0].is_closed()
    _shot(page, "live-3d")
    page.close()


def test_session_review_zoom_and_csv_export(browser_ctx):
    base = browser_ctx["base"]
    page = browser_ctx["ctx"].new_page()
    page.goto(base + "/sessions")
    page.wait_for_selector("a.session-link")
    _shot(page, "sessions")
    page.click(f"a.session-link[href='/sessions/{STATE['sid']}']")
    _wait(page, "window.__talus && window.__talus.loads >= 1")
    whole = page.evaluate("window.__talus.range")
    assert page.evaluate("window.__talus.points") > 100
    assert "passive" in page.inner_text("#metrics")
    _check_metrics_header_and_sign_convention(page)
    page.click("#zoom-in")
    _wait(page, "window.__talus.loads >= 2")
    zoomed = page.evaluate("window.__talus.range")
    assert zoomed[1] - zoomed[0] == pytest.approx((whole[1] - whole[0]) / 2, rel=1e-6)
    page.click("#pan-right")
    _wait(page, "window.__talus.loads >= 3")
    panned = page.evaluate("window.__talus.range")
    assert panned[0] > zoomed[0]
    # drag across the middle third of the first plot: that range is loaded
    box = page.locator("#plots .u-over").first.bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] / 3, y)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] / 2, y, steps=5)
    page.mouse.move(box["x"] + 2 * box["width"] / 3, y, steps=5)
    page.mouse.up()
    _wait(page, "window.__talus.loads >= 4")
    dragged = page.evaluate("window.__talus.range")
    w = panned[1] - panned[0]
    assert dragged[0] == pytest.approx(panned[0] + w / 3, abs=0.02 * w)
    assert dragged[1] == pytest.approx(panned[0] + 2 * w / 3, abs=0.02 * w)
    panned = dragged
    # scrub the shared cursor: the 3D view gets the pose under it
    page.locator("#cursor").fill("500")
    _wait(page, "(window.__talus.posesSent || 0) >= 1")
    with page.expect_download() as dl:
        page.click("#export-csv")
    text = open(dl.value.path()).read()
    rows = list(csv.DictReader(io.StringIO(text)))
    t = [float(r["t_s"]) for r in rows]
    assert {"t_s", "theta_rad", "tau_robot_nm", "tau_ankle_nm"} <= set(rows[0])
    assert min(t) >= panned[0] - 1e-9 and max(t) <= panned[1] + 1e-9
    # every stored sample of the range, at full rate (the API's own count of the range)
    token = api_token(base)
    q = f"t0={panned[0]!r}&t1={panned[1]!r}&format=json"
    stored = api_get(base, f"/sessions/{STATE['sid']}/samples?{q}", token)
    assert len(rows) == stored["n"] > 0.5 * (panned[1] - panned[0]) * 2000
    dt = sorted(b - a for a, b in zip(t, t[1:], strict=False))
    assert dt[0] > 0 and dt[len(dt) // 2] == pytest.approx(0.0005)
    _shot(page, "review")
    page.close()


def test_missing_session_says_not_found(browser_ctx):
    page = browser_ctx["ctx"].new_page()
    requests: list[str] = []
    page.on("request", lambda req: requests.append(req.url))
    page.goto(browser_ctx["base"] + "/sessions/987654")
    page.wait_for_selector("#session-not-found")
    assert "Session 987654 not found" in page.inner_text("#session-not-found")
    assert page.evaluate("document.querySelectorAll('.uplot, iframe').length") == 0
    assert not [u for u in requests if "/viewer/" in u]
    page.close()


def test_subject_progress(browser_ctx):
    base = browser_ctx["base"]
    page = browser_ctx["ctx"].new_page()
    page.goto(base + "/subjects")
    page.click("a.subject-link")
    _wait(page, "window.__talus && window.__talus.progress >= 1")
    assert page.evaluate("window.__talus.bode") is True
    assert page.evaluate("document.querySelectorAll('#progress .uplot').length") == 4
    assert "Stiffness K" in page.inner_text("#params")
    e_plot = page.locator("#progress .plot[title]")
    assert "e (eq. 5.1, RMS vs robot torque)" in e_plot.inner_text()
    assert "not an accuracy measure" in e_plot.get_attribute("title")
    with page.expect_download() as dl:
        page.click("#export-progress-csv")
    head = open(dl.value.path()).readline()
    assert head.startswith("session_id,")
    _shot(page, "subject")
    page.close()


def test_admin_adds_a_subject(browser_ctx):
    base = browser_ctx["base"]
    page = browser_ctx["ctx"].new_page()
    page.goto(base + "/subjects")
    page.wait_for_selector("a.subject-link")
    before = page.evaluate("document.querySelectorAll('a.subject-link').length")
    # a foot length of 3 m (typed in cm, as listed): the field's message in words and the
    # page's unit, and nothing added
    assert "Foot length (cm) *" in page.inner_text("#add-subject")
    page.fill("#new-code", "BR-BAD-1")
    page.fill("#new-body-mass", "70")
    page.fill("#new-foot-length", "300")
    page.select_option("#new-side", "left")
    page.click("#add-subject-button")
    page.wait_for_selector("#new-subject-error:not([hidden])")
    error = page.inner_text("#new-subject-error")
    assert "foot_length_m" not in error and "Foot length must be less than 40 cm" in error, error
    assert page.evaluate("document.querySelectorAll('a.subject-link').length") == before
    token = api_token(base)
    codes = {s["code"] for s in _items(api_get(base, "/subjects", token))}
    assert "BR-BAD-1" not in codes
    page.fill("#new-code", "BR-NEW-1")
    page.fill("#new-foot-length", "26")
    page.click("#add-subject-button")
    page.wait_for_selector("a.subject-link:text('BR-NEW-1')")
    assert page.is_hidden("#new-subject-error")
    codes = {s["code"] for s in _items(api_get(base, "/subjects", token))}
    assert "BR-NEW-1" in codes
    _shot(page, "subjects-add")
    page.click("a.subject-link:text('BR-NEW-1')")
    page.click("#edit-subject-button")
    assert page.input_value("#edit-foot-length") == "26"
    page.fill("#edit-foot-length", "27")
    page.fill("#edit-notes", "edited in the browser")
    page.click("#save-subject")
    page.wait_for_function(
        "(document.getElementById('subject-summary') || {}).textContent?.includes('27.0 cm')")
    assert "edited in the browser" in page.inner_text("#subject-summary")
    page.close()


def test_clinician_sees_no_subject_controls(browser_ctx):
    import json
    import urllib.request

    from tests.browser._stack import PASSWORD

    base = browser_ctx["base"]
    body = json.dumps({"username": "clin-1", "password": PASSWORD, "role": "clinician"}).encode()
    req = urllib.request.Request(base + "/api/v1/users", data=body, headers={
        "Authorization": f"Bearer {api_token(base)}", "Content-Type": "application/json"})
    urllib.request.urlopen(req).close()
    ctx = browser_ctx["ctx"].browser.new_context()
    ctx.set_default_timeout(60_000)
    ctx.set_default_navigation_timeout(60_000)
    try:
        page = ctx.new_page()
        login(page, base, username="clin-1", next_path="/subjects")
        page.wait_for_selector("a.subject-link")
        assert page.locator("#add-subject").count() == 0
        page.click("a.subject-link")
        page.wait_for_selector("#subject-summary")
        assert page.locator("#edit-subject-button, #edit-subject").count() == 0
    finally:
        ctx.close()


def _items(resp):
    if isinstance(resp, list):
        return resp
    return next(v for v in resp.values() if isinstance(v, list))


def test_expired_session_is_announced(browser_ctx):
    page = browser_ctx["ctx"].new_page()
    page.goto(browser_ctx["base"] + "/sessions")    # a new tab: its token from the cookie
    page.wait_for_selector("a.session-link")
    page.evaluate("sessionStorage.setItem('talus_token', 'e30.eyJleHAiOjF9.x')")  # exp 1970
    page.reload()
    page.wait_for_selector(".expired")
    assert "session has expired" in page.inner_text(".expired")
    _shot(page, "expired")
    page.close()


def test_no_request_left_our_origin(browser_ctx):
    own = browser_ctx["base"].split("://", 1)[1]
    hosts = {h for h in browser_ctx["hosts"] if not h.startswith(("data:", "blob:", "about:"))}
    assert hosts == {own}
    assert not browser_ctx["errors"], browser_ctx["errors"]
