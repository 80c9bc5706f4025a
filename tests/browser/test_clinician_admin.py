"""In Debian's chromium against the real stack with a simulated robot: the admin
pages (users: add, role, password, disable; audit log: filters, CSV), the live page's
fixes (a phase chosen before Start shows once; after Stop the phase metrics freeze at the
stored values; the 3D view fills its panel and follows the angle), and the review page's
report button and zoomed JSON export.

Like test_dashboard.py, the tests run in file order on one stack and wait on conditions,
never for a fixed time.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from tests.browser._stack import ARTIFACTS, PASSWORD, api_get, api_token, login

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

STATE: dict = {}
WAIT_S = 60.0
NEW_USER, NEW_PASSWORD = "clin-16", "first-password-16"


@pytest.fixture(scope="module")
def ctx(browser_ctx):
    """A context of its own that may evaluate the tests' probes (``bypass_csp``: the pages'
    Content-Security-Policy forbids eval); :func:`test_admin_pages_pass_the_csp` checks
    the pages under the policy."""
    c = browser_ctx["ctx"].browser.new_context(viewport={"width": 1500, "height": 1100},
                                               accept_downloads=True, bypass_csp=True)
    c.set_default_timeout(60_000)
    c.set_default_navigation_timeout(60_000)
    yield c
    c.close()


def _wait(page, expr: str, timeout_s: float = WAIT_S):
    page.wait_for_function(expr, timeout=timeout_s * 1000, polling=100)
    return page.evaluate(expr)


def _until(fn, timeout_s: float = WAIT_S, what: str = "condition"):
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


def _can_log_in(base: str, username: str, password: str) -> bool:
    try:
        api_token(base, username, password)
        return True
    except urllib.error.HTTPError as e:
        assert e.code == 401, e.code
        return False


def _sample_time_passes(page, seconds: float) -> None:
    now = "(window.__talus.state && window.__talus.state.last_t_s)"
    t = _wait(page, now)
    _wait(page, f"{now} >= {t + seconds}")


def _metrics_rows(page) -> list[list[str]]:
    return page.evaluate("[...document.querySelectorAll('#metrics tbody tr')]"
                         ".map(r => [...r.cells].map(c => c.textContent))")


# ---- admin pages ---------------------------------------------------------------------------

def test_admin_manages_users(browser_ctx, ctx):
    base = browser_ctx["base"]
    page = ctx.new_page()
    login(page, base, next_path="/live")
    STATE["admin_page"] = page
    # the navigation offers the admin pages to an admin
    page.click(".topbar nav a[href='/admin/users']")
    page.wait_for_url(f"{base}/admin/users")
    _wait(page, "window.__talus && window.__talus.loads >= 1")
    # a short password: the API's message, nobody added
    page.fill("#new-username", NEW_USER)
    page.fill("#new-password", "short")
    page.evaluate("document.getElementById('new-password').removeAttribute('minlength')")
    page.click("#add-user-button")
    page.wait_for_selector("#new-user-error:not([hidden])")
    # in words: the field's name as the form calls it, no field key
    assert "Password must have at least 8 characters" in page.inner_text("#new-user-error")
    assert page.locator(f"tr[data-user='{NEW_USER}']").count() == 0
    page.fill("#new-password", NEW_PASSWORD)
    page.select_option("#new-role", "clinician")
    page.click("#add-user-button")
    row = page.locator(f"tr[data-user='{NEW_USER}']")
    row.wait_for()
    assert row.locator("select.role").input_value() == "clinician"
    assert _can_log_in(base, NEW_USER, NEW_PASSWORD)
    token = api_token(base)
    users = {u["username"]: u for u in api_get(base, "/users", token)}
    assert users[NEW_USER]["role"] == "clinician"
    # the role: therapist, then back to clinician
    loads = page.evaluate("window.__talus.loads")
    row.locator("select.role").select_option("therapist")
    _wait(page, f"window.__talus.loads > {loads}")
    assert {u["username"]: u for u in api_get(base, "/users", token)}[NEW_USER]["role"] \
        == "therapist"
    loads = page.evaluate("window.__talus.loads")
    page.locator(f"tr[data-user='{NEW_USER}'] select.role").select_option("clinician")
    _wait(page, f"window.__talus.loads > {loads}")
    # reset the password: the old one stops working, the new one works
    row = page.locator(f"tr[data-user='{NEW_USER}']")
    row.locator("button.reset-password").click()
    row.locator("input.new-password").fill(PASSWORD)
    loads = page.evaluate("window.__talus.loads")
    row.locator("button.save-password").click()
    _wait(page, f"window.__talus.loads > {loads}")
    assert not _can_log_in(base, NEW_USER, NEW_PASSWORD)
    assert _can_log_in(base, NEW_USER, PASSWORD)
    # disable: no login; enable: login again
    loads = page.evaluate("window.__talus.loads")
    page.locator(f"tr[data-user='{NEW_USER}'] button.disable").click()
    _wait(page, f"window.__talus.loads > {loads}")
    assert page.locator(f"tr[data-user='{NEW_USER}'] .status").inner_text() == "disabled"
    assert not _can_log_in(base, NEW_USER, PASSWORD)
    loads = page.evaluate("window.__talus.loads")
    page.locator(f"tr[data-user='{NEW_USER}'] button.enable").click()
    _wait(page, f"window.__talus.loads > {loads}")
    assert _can_log_in(base, NEW_USER, PASSWORD)
    # an admin cannot lock themselves out from this page
    me = page.locator("tr[data-user='admin']")
    assert me.locator("button.disable").is_disabled() and me.locator("select.role").is_disabled()
    _shot(page, "admin-users")


def test_a_clinician_has_no_admin_pages(browser_ctx):
    base = browser_ctx["base"]
    other = browser_ctx["ctx"].browser.new_context(bypass_csp=True)
    other.set_default_timeout(60_000)
    try:
        page = other.new_page()
        login(page, base, username=NEW_USER, next_path="/sessions")
        page.wait_for_selector(".topbar nav a[href='/sessions']")
        assert page.locator(".topbar nav a[href^='/admin']").count() == 0
        page.goto(base + "/admin/audit")
        page.wait_for_selector("#admin-forbidden")
        assert page.locator("#audit").count() == 0
    finally:
        other.close()
    token = api_token(base, NEW_USER, PASSWORD)
    req = urllib.request.Request(base + "/api/v1/audit",
                                 headers={"Authorization": f"Bearer {token}"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req)
    assert e.value.code == 403


# ---- live page ------------------------------------------------------------------------------

def test_phase_chosen_before_start_shows_once(browser_ctx, ctx):
    base = browser_ctx["base"]
    page = ctx.new_page()
    page.goto(base + "/live/sim-1?view3d=1")
    STATE["live"] = page
    _wait(page, "window.__talus && window.__talus.draws > 5 && window.__talus.lastT > 0")
    page.select_option("#subject", label="SIM-01")
    page.fill("#kv", "30")
    page.click("button[data-phase=passive]")          # chosen before recording
    _sample_time_passes(page, 0.5)
    page.click("#start")
    _wait(page, "window.__talus.session && window.__talus.session.id")
    sid = page.evaluate("window.__talus.session.id")
    STATE["sid"] = sid
    _wait(page, "document.querySelector('#metrics tbody').textContent.includes('(current)')")
    _sample_time_passes(page, 2.0)
    rows = _metrics_rows(page)
    assert [r[0] for r in rows] == ["passive (current)"], rows
    page.click("button[data-phase=active-1]")
    _wait(page, "window.__talus.state.phases.length >= 2")
    _sample_time_passes(page, 2.5)
    rows = _metrics_rows(page)
    assert [r[0] for r in rows] == ["active-1 (current)", "passive"], rows
    detail = api_get(base, f"/sessions/{sid}", api_token(base))
    assert [p["mode"] for p in detail["phases"]] == ["passive", "active-1"]


def test_3d_view_fills_its_panel(browser_ctx):
    """The shank and foot fill the 3D panel (that the scene follows the angle is checked
    without a browser: tests/server/dashboard/test_viewer_follow.py)."""
    page = STATE["live"]
    if page.locator("#viewer").count() == 0:
        pytest.skip("the 3D view is off on this machine")
    frame = page.frame_locator("#viewer")
    frame.locator("text=Talus live sim-1").first.wait_for(timeout=120_000)
    _sample_time_passes(page, 3.0)                 # a few frames drawn
    png = page.locator("#viewer").screenshot(path=str(ARTIFACTS / "view3d.png"))
    from PIL import Image
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w = img.shape[:2]
    spread = img.max(axis=2) - img.min(axis=2)
    model = (spread > 25) | (img.max(axis=2) < 100)     # coloured or dark: not the white
    model[: int(0.17 * h)] = False                       # background or the grey grid; and
    model[: int(0.38 * h), : int(0.49 * w)] = False      # not viser's title and notice
    if model.sum() < 300:
        pytest.skip("the 3D view did not draw (no WebGL in this browser)")
    rows = np.flatnonzero(model.sum(axis=1) >= 3) / h
    # the leg reaches from the top of the panel (under viser's title) to its lower part
    assert rows.min() < 0.3 and rows.max() - rows.min() > 0.6, (rows.min(), rows.max())


def test_metrics_freeze_at_the_stored_values_after_stop(browser_ctx):
    base = browser_ctx["base"]
    page = STATE["live"]
    sid = STATE["sid"]
    page.click("#stop")
    _wait(page, "document.querySelector('#rec-state').textContent === 'Not recording'")
    _wait(page, "document.querySelector('#metrics').dataset.stored === 'final'")
    shown = _metrics_rows(page)
    token = api_token(base)
    detail = api_get(base, f"/sessions/{sid}", token)
    stored = [m for m in detail["metrics"] if m["phase_id"] is not None][::-1]  # newest first
    assert [r[0] for r in shown] == [f"{m['label']} (stored)" for m in stored]
    assert stored[-1]["label"] == "passive"
    for r, m in zip(shown, stored, strict=True):
        rmse = "—" if m["rmse_nm"] is None else f"{m['rmse_nm']:.3f}"
        e = "—" if m["e_percent"] is None else f"{m['e_percent']:.1f}"
        assert (r[2], r[3]) == (rmse, e), (r, m)
    # the robot keeps sending: the table does not move any more
    _sample_time_passes(page, 3.0)
    assert _metrics_rows(page) == shown
    _shot(page, "live-after-stop")


# ---- review: report button, zoomed JSON export ---------------------------------------------

def _api(base: str, token: str):
    """``call(method, path, body)``: one JSON request to the API as ``token``'s user."""
    def call(method: str, path: str, body=None):
        req = urllib.request.Request(
            base + "/api/v1" + path, method=method,
            data=None if body is None else json.dumps(body).encode(),
            headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
        with urllib.request.urlopen(req) as r:
            return json.load(r)
    return call


def _recorded_session(base: str) -> int:
    """The session the live tests recorded, or (run alone) a few seconds recorded now."""
    if "sid" in STATE:
        return STATE["sid"]
    token = api_token(base)
    call = _api(base, token)

    sid = call("POST", "/sessions", {"robot_id": "sim-1", "subject_id": 1,
                                     "estimator": "kalman"})["id"]
    _until(lambda: call("GET", f"/sessions/{sid}")["n_samples"] > 8000, what="samples")
    call("POST", f"/sessions/{sid}/stop")
    STATE["sid"] = sid
    return sid


def test_review_report_button_and_zoomed_json_export(browser_ctx, ctx, tmp_path):
    base = browser_ctx["base"]
    sid = _recorded_session(base)
    page = ctx.new_page()
    page.goto(f"{base}/sessions/{sid}")
    _wait(page, "window.__talus && window.__talus.loads >= 1")
    with page.expect_download() as dl:
        page.click("#report-pdf")
    pdf = open(dl.value.path(), "rb").read()
    assert pdf.startswith(b"%PDF-")
    assert dl.value.suggested_filename == f"talus-session-{sid}.pdf"
    if shutil.which("pdftotext"):
        f = tmp_path / "r.pdf"
        f.write_bytes(pdf)
        text = subprocess.run(["pdftotext", str(f), "-"], capture_output=True, text=True,
                              check=True).stdout
        assert f"subject SIM-01, session {sid}" in text and " N m" in text
    page.click("#zoom-in")
    _wait(page, "window.__talus.loads >= 2")
    view = page.evaluate("window.__talus.range")
    with page.expect_download() as dl:
        page.click("#export-json")
    body = json.load(open(dl.value.path()))
    t = body["columns"]["t_s"]
    assert min(t) >= view[0] - 1e-9 and max(t) <= view[1] + 1e-9
    assert body["n"] == len(t) > 0.5 * (view[1] - view[0]) * 2000
    with page.expect_download() as dl:
        page.click("#export-csv")
    rows = list(csv.DictReader(io.StringIO(open(dl.value.path()).read())))
    assert len(rows) == body["n"]
    page.close()


def test_audit_log_filters_and_csv(browser_ctx):
    base = browser_ctx["base"]
    page = STATE["admin_page"]
    # something for the filters to find: the clinician downloads the session report
    token = api_token(base, NEW_USER, PASSWORD)
    api_get(base, f"/sessions/{_recorded_session(base)}/report?format=pdf", token, raw=True)
    page.goto(base + "/admin/audit")
    _wait(page, "window.__talus && window.__talus.loads >= 1")
    page.select_option("#f-user", NEW_USER)
    page.fill("#f-action", "export")
    loads = page.evaluate("window.__talus.loads")
    page.click("#audit-apply")
    _wait(page, f"window.__talus.loads > {loads}")
    rows = page.evaluate("[...document.querySelectorAll('#audit tr[data-action]')]"
                         ".map(r => [r.querySelector('.who').textContent, "
                         "r.querySelector('.what').textContent, "
                         "r.querySelector('.target').textContent])")
    assert rows and all(r[0] == NEW_USER and r[1] == "export" for r in rows)
    assert [NEW_USER, "export", f"session:{STATE['sid']}"] in rows
    # by subject: the session's entries belong to its subject
    page.select_option("#f-user", "")
    page.fill("#f-action", "")
    page.select_option("#f-subject", label="SIM-01")
    loads = page.evaluate("window.__talus.loads")
    page.click("#audit-apply")
    _wait(page, f"window.__talus.loads > {loads}")
    targets = page.evaluate("[...document.querySelectorAll('#audit tr[data-action] .target')]"
                            ".map(t => t.textContent)")
    assert targets and f"session:{STATE['sid']}" in targets
    assert all(t in ("subject:1", "subjects") or t.startswith("session:") for t in targets)
    # dates: nothing from tomorrow on
    page.select_option("#f-subject", "")
    page.fill("#f-since", time.strftime("%Y-%m-%d", time.localtime(time.time() + 86400 * 2)))
    loads = page.evaluate("window.__talus.loads")
    page.click("#audit-apply")
    _wait(page, f"window.__talus.loads > {loads}")
    assert page.evaluate("window.__talus.rows") == 0
    # the CSV holds what the filter shows
    page.fill("#f-since", "")
    page.select_option("#f-user", NEW_USER)
    page.click("#audit-apply")
    with page.expect_download() as dl:
        page.click("#audit-csv")
    rows = list(csv.DictReader(io.StringIO(open(dl.value.path()).read())))
    assert rows and {"at", "username", "action", "target", "detail"} <= set(rows[0])
    assert all(r["username"] == NEW_USER for r in rows)
    _shot(page, "admin-audit")
    page.close()


def test_admin_pages_pass_the_csp(browser_ctx):
    """Under the pages' Content-Security-Policy (no bypass) the admin pages draw and the
    browser reports no violation."""
    base = browser_ctx["base"]
    strict = browser_ctx["ctx"].browser.new_context()
    strict.set_default_timeout(60_000)
    try:
        page = strict.new_page()
        messages: list[str] = []
        page.on("console", lambda m: messages.append(m.text))
        login(page, base, next_path="/admin/users")
        page.wait_for_selector(f"tr[data-user='{NEW_USER}']")
        page.goto(base + "/admin/audit")
        page.wait_for_selector("#audit tr[data-action]")
        csp = [m for m in messages if "Content Security Policy" in m]
        assert not csp, csp
    finally:
        strict.close()


# ---- a robot's page: the daily robot check --------------------------------------------------

def test_robot_page_runs_the_check_and_shows_its_history(browser_ctx):
    """The admin runs the robot check from the robot's page (under the pages' CSP): the new
    version appears with the friction both ways; a second check shows the change since the
    first; a clinician sees the history but may not run one."""
    base = browser_ctx["base"]
    strict = browser_ctx["ctx"].browser.new_context()
    strict.set_default_timeout(120_000)
    try:
        page = strict.new_page()
        messages: list[str] = []
        page.on("console", lambda m: messages.append(m.text))
        login(page, base, next_path="/robots/robot-check-ui")
        page.wait_for_selector("#run-check:not([disabled])")
        assert page.locator("#check-history tbody tr").count() == 0
        page.click("#run-check")
        page.wait_for_selector("#check-history tbody tr[data-version='1']")
        text = page.inner_text("#latest-friction")
        assert "in dorsiflexion" in text and "in plantarflexion" in text
        assert "first check" in page.inner_text("#latest-change")
        page.click("#run-check")
        page.wait_for_selector("#check-history tbody tr[data-version='2']")
        assert "+.static_nm" in page.inner_text("#latest-change")
        _shot(page, "robot-page")
        assert not [m for m in messages if "Content Security Policy" in m]
    finally:
        strict.close()
    other = browser_ctx["ctx"].browser.new_context(bypass_csp=True)
    other.set_default_timeout(60_000)
    try:
        page = other.new_page()
        login(page, base, username=NEW_USER, next_path="/robots/robot-check-ui")
        page.wait_for_selector("#check-history tbody tr[data-version='2']")
        assert page.locator("#run-check[disabled]").count() == 1
        assert "Only a therapist or an administrator" in page.inner_text("#run-why")
    finally:
        other.close()


# ---- the profile check: a robot that no longer fits its profile -----------------------------

def test_profile_finding_on_the_live_page_the_tile_and_the_review(browser_ctx, ctx):
    """A session whose profile has half the simulated robot's friction (the robot 'has
    drifted' to twice its profile): the worker's profile check names the friction on the
    live page, on the robot's overview tile, and as an event of the session."""
    from server.cli.stack import sim_profile
    base = browser_ctx["base"]
    token = api_token(base)
    call = _api(base, token)

    nominal = sim_profile()
    f = nominal.friction
    drifted = nominal.with_changes(friction={**f.to_dict(), "static_nm": f.static_nm / 2,
                                             "coulomb_nm": f.coulomb_nm / 2})
    subj = call("POST", "/subjects", {"code": "PC-01", "body_mass_kg": 70.0,
                                      "foot_length_m": 0.26, "affected_side": "left"})
    call("POST", f"/subjects/{subj['id']}/profiles", {"robot_id": "sim-1",
                                                       "profile": drifted.to_dict()})
    sid = call("POST", "/sessions", {"robot_id": "sim-1", "subject_id": subj["id"],
                                     "estimator": "kalman"})["id"]
    try:
        page = ctx.new_page()
        login(page, base, next_path="/live/sim-1")
        expr = ("(() => { const p = document.getElementById('s-profile');"
                " return p && !p.hidden && p.textContent.includes('above its profile'); })()")
        _wait(page, expr, timeout_s=90.0)
        assert "static friction" in page.inner_text("#s-profile")
        # a medium-priority alarm: yellow and announced, not a high one's red banner
        assert "alarm-medium" in page.get_attribute("#s-profile", "class")
        assert page.get_attribute("#s-profile", "role") == "alert"
        assert page.get_attribute("#profile-robot-link", "href") == "/robots/sim-1"
        # and, finding or not, the robot's page is one click from its live page
        assert page.get_attribute("#robot-page-link", "href") == "/robots/sim-1"
        _shot(page, "live-profile-check")
        page.goto(base + "/robots")
        _wait(page, "(window.__talus.robots['sim-1'] || {}).profile"
                    " && window.__talus.robots['sim-1'].profile.includes('above its profile')")
        assert "above its profile" in page.inner_text("[data-robot='sim-1'] .t-profile")
        page.close()
        events = call("GET", f"/sessions/{sid}")["events"]
        found = [e for e in events if e["kind"] == "profile_check"]
        assert found and found[0]["payload"]["findings"][0]["parameter"] == "friction.static_nm"
        # a few seconds recorded after the finding, for the intervals below
        _until(lambda: (call("GET", f"/sessions/{sid}").get("last_sample_t_s") or 0.0)
               > found[0]["t_s"] + 4.0, what="samples after the finding")
    finally:
        call("POST", f"/sessions/{sid}/stop")
    # the stopped session's metrics and its report carry the finding
    detail = call("GET", f"/sessions/{sid}")
    overall = next(m for m in detail["metrics"] if m["phase_id"] is None)
    assert overall["profile_check"]["ok"] is False
    assert overall["profile_check"]["findings"][0]["parameter"] == "friction.static_nm"
    from sessions.reports.build import observability_notes
    notes = observability_notes([], detail["events"])
    assert any(n.startswith("Profile check: robot static friction") for n in notes)
    # from the finding on, the live intervals' proven band held the friction measured
    t_found = found[0]["t_s"]
    req = urllib.request.Request(base + f"/api/v1/sessions/{sid}/samples?format=csv",
                                 headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req) as r:
        rows = list(csv.DictReader(io.StringIO(r.read().decode())))
    width = {"before": [], "after": []}
    for row in rows:
        if row.get("held") in ("1", "1.0", "True") and row["tau_ankle_min_nm"]:
            w = float(row["tau_ankle_max_nm"]) - float(row["tau_ankle_min_nm"])
            width["after" if float(row["t_s"]) > t_found + 0.1 else "before"].append(w)
    assert width["before"] and width["after"]
    assert np.median(width["after"]) > np.median(width["before"]) + f.static_nm
