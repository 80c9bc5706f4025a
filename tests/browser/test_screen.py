"""What the screen says against the real stack (``server.cli.stack --simulate``) in Debian's
chromium: the estimation worker killed (SIGKILL) raises "Estimation stopped" on the live page
and the overview tile within a second and clears it when the supervisor has it back, the
review page shows the interruption; a clinician finds no robot control to use; the API
pages its lists; ``/docs`` draws every operation.

The tests run in file order on one stack of their own (the worker is killed here, which
the other modules' stacks must not see) and wait on conditions, never for a fixed time.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time
import urllib.request
from pathlib import Path

import pytest

from tests.browser._stack import (
    ARTIFACTS,
    CHROMIUM,
    PASSWORD,
    ROOT,
    api_token,
    launch,
    login,
    running_stack,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(400)]

WAIT_S = 60.0
#: the alarm must be on screen this soon after the kill (s)
RAISED_WITHIN_S = 1.0
STATE: dict = {}
CLINICIAN = "clin-screen"


@pytest.fixture(scope="module")
def stack_dir():
    import shutil
    if not shutil.which(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is not installed (scripts/setup installs it)")
    if not (ROOT / "web" / "static" / "vendor" / "live.js").exists():
        pytest.skip("the dashboard bundle is not built: cd web && npm ci && npm run build")
    with running_stack(log_name="stack-screen.log") as (base, data_dir):
        yield base, data_dir


@pytest.fixture(scope="module")
def ctx(stack_dir):
    from playwright.sync_api import sync_playwright
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = launch(p)
        c = browser.new_context(viewport={"width": 1500, "height": 1100}, bypass_csp=True)
        c.set_default_timeout(60_000)
        c.set_default_navigation_timeout(60_000)
        yield c
        c.close()
        browser.close()


def _api(base: str, token: str):
    def call(method: str, path: str, body=None, raw: bool = False):
        req = urllib.request.Request(
            base + "/api/v1" + path, method=method,
            data=None if body is None else json.dumps(body).encode(),
            headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
        with urllib.request.urlopen(req) as r:
            return r if raw else json.load(r)
    return call


def _wait(page, expr: str, timeout_s: float = WAIT_S):
    page.wait_for_function(expr, timeout=timeout_s * 1000, polling=50)
    return page.evaluate(expr)


def _worker_pids(data_dir: Path) -> list[int]:
    """The stack's ``talus worker`` processes (their command line names our data dir)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"worker" in argv and str(data_dir).encode() in argv:
            out.append(int(d.name))
    return out


#: a role="alert" element whose text says the estimation stopped
ALARM_JS = ("[...document.querySelectorAll('[role=alert]')].some(e => e.offsetParent !== null"
            " && /estimation stopped/i.test(e.textContent))")
#: in the page: when such an element first appeared (wall time) and what the header and
#: the readouts said then; when it went again (the worker back within a few seconds)
WATCH_JS = """() => {
  window.__alarm = null;
  const q = (s) => document.querySelector(s);
  const look = () => {
    const on = ALARM;
    const a = window.__alarm;
    if (a == null && on) {
      window.__alarm = {at: Date.now() / 1000, conn: (q('#conn') || {}).textContent || '',
        stale: !!q('.readout.stale[data-of=r-ankle]'),
        age: (q('#r-ankle-age') || {}).textContent || ''};
    } else if (a != null && a.gone == null && !on) {
      a.gone = Date.now() / 1000;
      a.back = (q('#estimation-box') || {}).textContent || '';
    }
  };
  new MutationObserver(look).observe(document.body, {subtree: true, childList: true,
    characterData: true, attributes: true});
}""".replace("ALARM", ALARM_JS)


def test_estimation_stopped_when_the_worker_is_killed(stack_dir, ctx):
    base, data_dir = stack_dir
    call = _api(base, api_token(base))
    subject = next(s for s in call("GET", "/subjects") if s["code"] == "SIM-01")
    sid = call("POST", "/sessions", {"robot_id": "sim-1", "subject_id": subject["id"],
                                     "estimator": "kalman"})["id"]
    STATE["sid"] = sid
    live = ctx.new_page()
    login(live, base, next_path="/live/sim-1")
    tiles = ctx.new_page()
    tiles.goto(base + "/robots")
    # estimates flow, no alarm yet
    _wait(live, "window.__talus.estimation && window.__talus.estimation.ok === true")
    _wait(tiles, "window.__talus.robots && window.__talus.robots['sim-1']")
    assert not live.evaluate(ALARM_JS)
    assert not tiles.evaluate(ALARM_JS)
    for p in (live, tiles):
        p.evaluate(WATCH_JS)
    pids = _worker_pids(data_dir)
    assert len(pids) == 1, pids
    t_kill = time.time()
    os.kill(pids[0], signal.SIGKILL)

    _wait(live, "window.__alarm != null", timeout_s=10)
    _wait(tiles, "window.__alarm != null", timeout_s=10)
    seen = live.evaluate("window.__alarm")
    at_live = seen["at"] - t_kill
    at_tile = tiles.evaluate("window.__alarm.at") - t_kill
    print(f"estimation stopped on screen {at_live:.2f} s (live), {at_tile:.2f} s (tile) "
          f"after the SIGKILL")
    assert at_live <= RAISED_WITHIN_S, at_live
    assert at_tile <= RAISED_WITHIN_S, at_tile
    # the header no longer said "Live"; the estimated readouts were greyed with their age
    assert "Estimation stopped" in seen["conn"], seen
    assert seen["stale"], seen
    assert re.fullmatch(r"last estimate \d+ s ago", seen["age"]), seen

    # the supervisor restarts the worker: the alarm goes, "Estimation back" says so
    _wait(live, "window.__alarm.gone != null", timeout_s=90)
    _wait(tiles, "window.__alarm.gone != null", timeout_s=30)
    seen = live.evaluate("window.__alarm")
    assert len(_worker_pids(data_dir)) == 1
    assert "Estimation back" in seen["back"], seen
    _wait(live, "document.getElementById('conn').textContent.trim() === '● Live'")
    assert not live.evaluate(ALARM_JS) and not tiles.evaluate(ALARM_JS)
    print(f"alarm cleared {seen['gone'] - t_kill:.1f} s after the kill")
    live.screenshot(path=str(ARTIFACTS / "estimation-back.png"), full_page=True)
    # the session holds the interruption
    events = call("GET", f"/sessions/{sid}")["events"]
    kinds = [e["kind"] for e in events]
    assert "estimation_lost" in kinds and "estimation_back" in kinds, kinds
    lost = next(e for e in events if e["kind"] == "estimation_lost")
    back = next(e for e in events if e["kind"] == "estimation_back")
    assert back["t_s"] > lost["t_s"]
    STATE["gap"] = (lost["t_s"], back["t_s"])
    live.close()
    tiles.close()


def test_the_review_shows_the_interruption(stack_dir, ctx):
    base, _ = stack_dir
    if "sid" not in STATE:
        pytest.skip("needs the recording of the worker-kill test")
    call = _api(base, api_token(base))
    sid = STATE["sid"]
    # the worker may have set the session live again, or the watch left it interrupted
    sess = call("GET", f"/sessions/{sid}")
    if sess["status"] != "completed":
        call("POST", f"/sessions/{sid}/stop")
    def exports() -> int:
        return sum(1 for e in call("GET", "/audit?action=export&limit=1000")
                   if e["target"] == f"session:{sid}")

    before = exports()
    page = ctx.new_page()
    login(page, base, next_path=f"/sessions/{sid}")
    _wait(page, "(document.getElementById('interruptions') || {hidden: true}).hidden === false")
    _wait(page, "window.__talus.loads >= 1")
    # times from the session's first sample (0 s), as in the report, not the robot's clock
    shown = page.text_content("#range")
    assert shown.startswith("0.00 – "), (shown, page.evaluate("window.__talus.range"))
    page.click("#zoom-in")            # the page draws again: still no export
    _wait(page, "window.__talus.loads >= 2")
    assert exports() == before
    text = page.text_content("#interruptions")
    assert "Estimation stopped at" in text, text
    _wait(page, "window.__talus.gapsDrawn >= 1")
    # the report says so too
    from sessions.reports.build import observability_notes
    notes = observability_notes([], call("GET", f"/sessions/{sid}")["events"])
    assert any(n.startswith("Estimation stopped 1 time(s)") for n in notes), notes
    page.close()


def test_a_clinician_finds_no_robot_control(stack_dir, ctx):
    """A clinician watches: the phase buttons, Stop robot and Start recording are disabled
    with the reason on hover (or absent), and merely watching writes no "refused" row."""
    base, _ = stack_dir
    call = _api(base, api_token(base))
    call("POST", "/users", {"username": CLINICIAN, "password": PASSWORD, "role": "clinician"})
    c = ctx.browser.new_context(viewport={"width": 1500, "height": 1100}, bypass_csp=True)
    c.set_default_timeout(60_000)
    try:
        page = c.new_page()
        login(page, base, username=CLINICIAN, next_path="/live/sim-1")
        _wait(page, "window.__talus.frames > 20 && window.__talus.controller !== undefined")
        for name in ("passive", "active-1", "Stop robot", "Start recording"):
            buttons = page.get_by_role("button", name=re.compile(re.escape(name)))
            for i in range(buttons.count()):
                b = buttons.nth(i)
                if b.is_visible():
                    assert b.is_disabled(), name
                    assert "may watch" in (b.get_attribute("title") or ""), name
        # the page has had time to do what it does on its own (mode changes, polls)
        t = page.evaluate("window.__talus.state.last_t_s")
        _wait(page, f"window.__talus.state.last_t_s > {t + 3}")
    finally:
        c.close()
    rows = call("GET", f"/audit?username={CLINICIAN}&limit=1000")
    assert [r for r in rows if r["action"] == "refused"] == [], rows


def _until_acknowledged(page, act, check: str, what: str) -> dict:
    """Do ``act()`` until the robot's acknowledged state passes ``check`` (a JS predicate
    of it): the robot refuses a command over its torque limit at its current reference,
    and a therapist would press again a moment later."""
    for _ in range(15):
        n = page.evaluate("window.__talus.commands")
        act()
        _wait(page, f"window.__talus.commands > {n}")
        ack = page.evaluate(f"(c => c && ({check}) && c)(window.__talus.acknowledged)")
        if ack:
            return ack
        assert "torque limit" in page.evaluate("window.__talus.commandError"), \
            page.evaluate("window.__talus.commandError")
        time.sleep(0.3)
    raise AssertionError(f"the robot never took {what}")


def test_controls_say_what_they_do(stack_dir, ctx):
    """K_v and B_v shown and sent; a typed value is marked until Apply or Enter sends it;
    after Stop robot a phase button asks for the gains, prefilled with those before the
    stop; Stop robot stands apart from the recording's "Stop recording"."""
    base, _ = stack_dir
    page = ctx.new_page()
    login(page, base, next_path="/live/sim-1")
    _wait(page, "window.__talus.controller && window.__talus.controller.accepts_commands")
    assert page.text_content("#stop").strip() == "■ Stop recording"
    assert page.evaluate("document.getElementById('robot-stop').closest('.controls') === null")
    assert page.is_hidden("#gains-unsent")
    # typed but not sent: marked; Enter sends it
    page.fill("#kv", "45")
    assert page.is_visible("#gains-unsent")
    _until_acknowledged(page, lambda: page.press("#kv", "Enter"),
                        "c.k_v_nm_per_rad === 45", "K_v 45")
    _wait(page, "document.getElementById('gains-unsent').hidden")
    # B_v too, by Apply
    page.fill("#bv", "2.5")
    assert page.is_visible("#gains-unsent")
    _until_acknowledged(page, lambda: page.click("#apply-gains"),
                        "c.b_v_nm_s_per_rad === 2.5 && c.k_v_nm_per_rad === 45", "B_v 2.5")
    _wait(page, "document.getElementById('gains-unsent').hidden")
    _wait(page, "document.getElementById('ctl-what').textContent.includes('B_v 2.5')")
    # the robot's stop; resuming asks for the gains, not the stop's zeros
    page.click("#robot-stop")
    _wait(page, "(c => c && c.mode === 'idle')(window.__talus.acknowledged)")
    page.click("button[data-phase='passive']")
    page.wait_for_selector("#resume-dialog[open]")
    assert page.input_value("#resume-kv") == "45"
    assert page.input_value("#resume-bv") == "2.5"
    def resume() -> None:
        if page.locator("#resume-dialog[open]").count() == 0:     # a refused resume
            page.click("button[data-phase='passive']")
            page.wait_for_selector("#resume-dialog[open]")
        page.click("#resume-go")

    ack = _until_acknowledged(
        page, resume,
        "c.mode === 'passive' && c.k_v_nm_per_rad === 45 && c.b_v_nm_s_per_rad === 2.5",
        "passive at the gains before the stop")
    assert ack["mode"] == "passive"
    page.close()


def test_whose_data_the_page_says(stack_dir, ctx):
    """A subject with no profile on the robot is recorded only after a confirmation that
    names the nominal model; the header names the subject being recorded, from the
    session, also on a page opened during the recording, whose subject box shows it."""
    from tests.support.store import EXAMPLE_SUBJECT
    base, _ = stack_dir
    call = _api(base, api_token(base))
    bare = call("POST", "/subjects", {**EXAMPLE_SUBJECT, "code": "NOPROF-1"})
    page = ctx.new_page()
    login(page, base, next_path="/live/sim-1")
    _wait(page, "document.querySelectorAll('#subject option').length > 2")
    page.select_option("#subject", label="NOPROF-1")
    page.click("#start")
    page.wait_for_selector("#nominal-dialog[open]")
    assert "nominal model" in page.text_content("#nominal-dialog")
    page.click("#nominal-cancel")
    assert page.locator("#nominal-dialog").count() == 0
    assert not page.evaluate("window.__talus.session")
    assert call("GET", "/sessions?status=live&robot_id=sim-1") == []
    # SIM-01 has its profile on sim-1: no question
    page.select_option("#subject", label="SIM-01")
    page.click("#start")
    _wait(page, "window.__talus.session && window.__talus.session.id")
    sid = page.evaluate("window.__talus.session.id")
    assert "recording SIM-01" in page.text_content("#rec-subject")
    other = ctx.new_page()
    login(other, base, next_path="/live/sim-1")
    _wait(other, f"(window.__talus.session || {{}}).id === {sid}")
    assert "recording SIM-01" in other.text_content("#rec-subject")
    assert other.evaluate("document.getElementById('subject').selectedOptions[0].textContent") \
        == "SIM-01"
    other.close()
    page.click("#stop")
    _wait(page, "document.querySelector('#rec-state').textContent === 'Not recording'")
    # recorded on the nominal model anyway: the review says so where the version would be
    page.select_option("#subject", label="NOPROF-1")
    page.click("#start")
    page.click("#nominal-go")
    _wait(page, "window.__talus.session && window.__talus.session.id")
    nominal_sid = page.evaluate("window.__talus.session.id")
    assert "nominal model" in page.text_content("#rec-subject")
    page.click("#stop")
    _wait(page, "document.querySelector('#rec-state').textContent === 'Not recording'")
    page.goto(f"{base}/sessions/{nominal_sid}")
    page.wait_for_selector("#profile-used")
    assert "nominal model" in page.text_content("#profile-used")
    assert call("GET", f"/sessions/{nominal_sid}")["subject_id"] == bare["id"]
    page.close()


def test_an_alert_at_the_limit_does_not_flap(stack_dir, ctx):
    """The subject's active torque limit set where the simulated subject's active torque
    goes back and forth across it: each active-torque alert stays raised at least its
    minimum time on, its banner speaks in words, and the tile does too."""
    import urllib.error

    from server.live.frames.alerts import MIN_ON_S
    base, _ = stack_dir
    call = _api(base, api_token(base))
    subject = next(s for s in call("GET", "/subjects?code=SIM-01"))
    sid = call("POST", "/sessions", {"robot_id": "sim-1", "subject_id": subject["id"],
                                     "estimator": "kalman",
                                     "params": {"active_torque_limit_nm": 5.0}})["id"]
    for _ in range(20):        # the robot refuses a mode over its torque limit: try again
        try:
            call("POST", "/robots/sim-1/command", {"v": 1, "mode": "active-1"})
            break
        except urllib.error.HTTPError as e:
            assert e.code == 422, e.code
            time.sleep(0.3)
    page = ctx.new_page()
    login(page, base, next_path="/live/sim-1")
    tiles = ctx.new_page()
    tiles.goto(base + "/robots")
    try:
        _wait(page, "window.__talus.state && window.__talus.state.last_t_s")
        t_start = page.evaluate("window.__talus.state.last_t_s")
        _wait(page, "window.__talus.alerts.some(a => a.kind === 'active_torque')", 90)
        text = page.text_content("#alert-text")
        assert "active_torque" not in text and "Active torque" in text, text
        tile = tiles.locator(".tile[data-robot=sim-1] li.alert[data-kind=active_torque]")
        if tile.count():
            assert tile.first.text_content().startswith("Active torque"), \
                tile.first.text_content()
        _wait(page, f"window.__talus.state.last_t_s > {t_start + 25}", 120)
        alerts = page.evaluate("window.__talus.alerts.filter(a => a.kind === 'active_torque')"
                               ".map(a => [a.state, a.t_s])")
    finally:
        page.close()
        tiles.close()
        call("POST", f"/sessions/{sid}/stop")
    raised = [t for st, t in alerts if st == "raised"]
    assert raised, alerts
    on_times = [t1 - t0 for (s0, t0), (s1, t1) in zip(alerts, alerts[1:], strict=False)
                if s0 == "raised" and s1 == "cleared"]
    print(f"active-torque alerts in 25 s: {len(raised)} raised, on for {on_times} s")
    assert all(on >= MIN_ON_S - 1e-3 for on in on_times), on_times
    assert len(raised) <= 25 / MIN_ON_S + 1


def test_the_subject_page_agrees_with_its_reports(stack_dir, ctx):
    """The demo subject's identified version (source "identification") is charted, not
    "No identified profile version yet"; the passive stiffness plotted is the one the
    reports give (measured in the session), not the profile's parameter."""
    base, _ = stack_dir
    call = _api(base, api_token(base))
    subject = call("GET", "/subjects?code=SIM-01")[0]
    identified = [p for p in call("GET", f"/subjects/{subject['id']}/profiles")
                  if str(p.get("source", "")).startswith("identification")]
    assert identified, "the demo subject has an identified version"
    page = ctx.new_page()
    login(page, base, next_path=f"/subjects/{subject['id']}")
    _wait(page, "window.__talus && window.__talus.identified != null")
    assert page.evaluate("window.__talus.identified") == len(identified)
    assert page.locator("text=No identified profile version yet").count() == 0
    _wait(page, "window.__talus.progressRows !== undefined")
    shown = {r["session_id"]: r["passive_stiffness_nm_per_rad"]
             for r in page.evaluate("window.__talus.progressRows")}
    rows = call("GET", f"/subjects/{subject['id']}/progress?format=json")
    rows = rows.get("rows", rows) if isinstance(rows, dict) else rows
    for r in rows:
        if r["mode"] == "all" and r["session_id"] in shown:
            assert shown[r["session_id"]] == r.get("passive_stiffness_nm_per_rad"), r
    page.close()


def test_docs_draws_every_operation(stack_dir, ctx):
    base, _ = stack_dir
    page = ctx.new_page()
    login(page, base, next_path="/docs")
    doc = page.evaluate("fetch('/openapi.json').then(r => r.json())")
    n_ops = sum(1 for methods in doc["paths"].values() for m in methods
                if m in ("get", "post", "put", "patch", "delete"))
    assert doc["openapi"].startswith("3.1")
    page.wait_for_function(f"document.querySelectorAll('.opblock').length >= {n_ops}",
                           timeout=WAIT_S * 1000, polling=200)
    drawn = page.evaluate("document.querySelectorAll('.opblock').length")
    assert drawn == n_ops >= 10, (drawn, n_ops)
    assert page.locator("text=Unable to render this definition").count() == 0
    page.close()


@pytest.mark.parametrize("width", [1280, 1440, 1920])
def test_no_page_wider_than_its_viewport(stack_dir, ctx, width):
    base, _ = stack_dir
    call = _api(base, api_token(base))
    subject = call("GET", "/subjects?code=SIM-01")[0]["id"]
    done = call("GET", "/sessions?status=completed&limit=1")
    if done:
        sid = done[0]["id"]
    else:                     # run alone: a few seconds recorded now
        sid = call("POST", "/sessions", {"robot_id": "sim-1", "subject_id": subject,
                                         "estimator": "kalman"})["id"]
        deadline = time.monotonic() + WAIT_S
        while (call("GET", f"/sessions/{sid}").get("n_samples") or 0) < 4000:
            assert time.monotonic() < deadline, "the session does not record"
            time.sleep(0.3)
        call("POST", f"/sessions/{sid}/stop")
    c = ctx.browser.new_context(viewport={"width": width, "height": 1000}, bypass_csp=True)
    c.set_default_timeout(60_000)
    try:
        page = c.new_page()
        login(page, base, next_path="/robots")
        wide = {}
        for path, ready in (("/robots", "window.__talus.frames > 5"),
                            ("/live/sim-1?view3d=0", "window.__talus.draws > 5"),
                            ("/sessions", "document.querySelectorAll('#sessions tbody tr')"
                                          ".length > 0"),
                            (f"/sessions/{sid}", "window.__talus.loads >= 1"),
                            ("/subjects", "document.querySelectorAll('table tbody tr').length"),
                            (f"/subjects/{subject}", "document.querySelector('h1')"),
                            ("/admin/users", "document.querySelectorAll('tbody tr').length"),
                            ("/admin/audit", "document.querySelectorAll('tbody tr').length"),
                            ("/account", "document.querySelector('h1')")):
            page.goto(base + path)
            _wait(page, ready)
            page.wait_for_timeout(300)        # late layout (plots sized to their box)
            w = page.evaluate("Math.max(document.documentElement.scrollWidth, "
                              "document.body.scrollWidth)")
            if w > width:
                wide[path] = w
        assert wide == {}, f"wider than {width} px: {wide}"
    finally:
        c.close()

