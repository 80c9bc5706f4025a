"""The clinic overview and driving a simulated robot from the live monitor, in chromium
against the real stack with three simulated robots (``--robots 3``).

The overview (the landing page after login) shows a tile per robot; a therapist records on
sim-2, presses ``active-2`` with K_v 60; the robot acknowledges it (the page shows the
robot's state, not the button's), and the stored phase says active-2, K_v 60, from the
sample the robot named. Waits are on conditions, never fixed times.
"""

from __future__ import annotations

import json
import time
import urllib.request

import pytest

from tests.browser._stack import (
    ARTIFACTS,
    CHROMIUM,
    PASSWORD,
    ROOT,
    api_get,
    api_token,
    launch,
    running_stack,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(400)]
WAIT_S = 60.0
ROBOTS = ("sim-1", "sim-2", "sim-3")


@pytest.fixture(scope="module")
def stack3():
    import shutil
    if not shutil.which(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is not installed (scripts/setup installs it)")
    if not (ROOT / "web" / "static" / "vendor" / "robots.js").exists():
        pytest.skip("the dashboard bundle is not built: cd web && npm ci && npm run build")
    with running_stack(["--robots", "3"], log_name="stack-robots.log") as (base, _):
        yield base


@pytest.fixture(scope="module")
def page(stack3):
    from playwright.sync_api import sync_playwright
    ARTIFACTS.mkdir(exist_ok=True)
    token = api_token(stack3)
    req = urllib.request.Request(
        stack3 + "/api/v1/users", method="POST",
        data=json.dumps({"username": "thera", "password": PASSWORD,
                         "role": "therapist"}).encode(),
        headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
    urllib.request.urlopen(req).close()
    with sync_playwright() as p:
        browser = launch(p)
        # the pages' CSP forbids eval; the test's own probes (wait_for_function) need it
        ctx = browser.new_context(viewport={"width": 1500, "height": 1100}, bypass_csp=True)
        ctx.set_default_timeout(60_000)
        ctx.set_default_navigation_timeout(60_000)
        pg = ctx.new_page()
        yield {"page": pg, "base": stack3, "token": token}
        ctx.close()
        browser.close()


def _wait(page, expr: str, timeout_s: float = WAIT_S):
    page.wait_for_function(expr, timeout=timeout_s * 1000, polling=100)
    return page.evaluate(expr)


def test_login_lands_on_the_overview_with_a_tile_per_robot(page):
    pg, base = page["page"], page["base"]
    pg.goto(base + "/login")
    pg.fill("#username", "thera")
    pg.fill("#password", PASSWORD)
    pg.click("#login-button")
    pg.wait_for_url(f"{base}/robots*")
    for rid in ROBOTS:
        _wait(pg, f"(r => r && r.controller && r.points > 20 && r.link !== 'offline')"
                  f"(window.__talus.robots[{rid!r}])")
    tiles = pg.evaluate("[...document.querySelectorAll('.tile')].map(t => t.dataset.robot)")
    assert [t for t in tiles if t in ROBOTS] == list(ROBOTS)
    robots = pg.evaluate("window.__talus.robots")
    for rid in ROBOTS:
        r = robots[rid]
        assert r["controller"]["accepts_commands"] is True
        assert r["controller"]["mode"] in ("passive", "active-2")     # ankle-test3 in a loop
        text = pg.inner_text(f".tile[data-robot={rid}]")
        assert r["controller"]["mode"] in text
    # the sparklines move: new active-torque points keep coming
    n = robots["sim-1"]["points"]
    _wait(pg, f"window.__talus.robots['sim-1'].points !== {n}")
    _wait(pg, "window.__talus.fps > 0")
    pg.screenshot(path=str(ARTIFACTS / "overview.png"), full_page=True)


def test_a_therapist_drives_the_robot_and_the_phase_is_stored_from_its_sample(page):
    pg, base, token = page["page"], page["base"], page["token"]
    pg.click(".tile[data-robot=sim-2]")
    pg.wait_for_url(f"{base}/live/sim-2*")
    _wait(pg, "window.__talus.controller && window.__talus.controller.accepts_commands")
    pg.select_option("#subject", label="SIM-02")
    pg.click("#start")
    _wait(pg, "window.__talus.session && window.__talus.session.id")
    sid = pg.evaluate("window.__talus.session.id")
    # the worker records from the first frame it takes after it learns of the session: a
    # command before that (a loaded machine) would rightly open the session in its phase
    deadline = time.monotonic() + WAIT_S
    while api_get(base, f"/sessions/{sid}", token)["first_sample_t_s"] is None:
        assert time.monotonic() < deadline, "the session does not record"
        time.sleep(0.2)
    pg.fill("#kv", "60")
    ack = None
    for _ in range(10):
        # the robot refuses a command over its torque limit at the current reference; a
        # therapist would press again a moment later
        n = pg.evaluate("window.__talus.commands")
        pg.click("button[data-phase='active-2']")
        _wait(pg, f"window.__talus.commands > {n}")
        ack = pg.evaluate("(c => c && c.mode === 'active-2' && c.k_v_nm_per_rad === 60 && c)"
                          "(window.__talus.acknowledged)")
        if ack:
            break
        assert "torque limit" in pg.evaluate("window.__talus.commandError"), \
            pg.evaluate("window.__talus.commandError")
        time.sleep(0.3)
    assert ack, "the robot never took active-2 with K_v 60"
    assert isinstance(ack["seq"], int)
    # the page shows what the robot acknowledged
    state_text = pg.inner_text("#ctl-state")
    assert "active-2" in state_text and "60" in state_text
    assert pg.evaluate("document.querySelector('button.phase.current').dataset.phase") == \
        "active-2"
    # wait until the session has stored a couple of seconds under the new state
    deadline = time.monotonic() + WAIT_S
    while api_get(base, f"/sessions/{sid}", token)["last_sample_t_s"] < ack["t_s"] + 2.0:
        assert time.monotonic() < deadline, "the session does not record"
        time.sleep(0.2)
    pg.screenshot(path=str(ARTIFACTS / "live-commanded.png"), full_page=True)
    pg.click("#stop")
    _wait(pg, "document.querySelector('#rec-state').textContent === 'Not recording'")
    detail = api_get(base, f"/sessions/{sid}", token)
    phase = [p for p in detail["phases"] if p["mode"] == "active-2" and p["k_v"] == 60.0]
    assert len(phase) == 1, detail["phases"]
    assert phase[0]["t_start_s"] == ack["t_s"]                   # from the robot's sample
    samples = api_get(base, f"/sessions/{sid}/samples?format=json&t0={ack['t_s'] - 0.01}"
                            f"&t1={ack['t_s'] + 0.01}", token)["columns"]
    i = samples["seq"].index(ack["seq"])
    assert abs(samples["t_s"][i] - ack["t_s"]) <= 0.5e-7     # JSON times: to 0.1 us
    assert samples["phase"][i] == "active-2" and samples["phase"][i - 1] != "active-2"
    events = [e for e in detail["events"] if e["kind"] == "controller"]
    assert any(e["payload"]["seq"] == ack["seq"] for e in events)
    # the robot's own stop: controller off at its next sample, acknowledged on the page
    pg.click("#robot-stop")
    stop = _wait(pg, "(c => c && c.mode === 'idle' && c)(window.__talus.acknowledged)")
    assert stop["k_v_nm_per_rad"] == 0.0 and stop["seq"] > ack["seq"]
    _wait(pg, "document.querySelector('#ctl-state').textContent.includes('idle')")
    audit = api_get(base, "/audit?limit=50", token)
    assert any(a["action"] == "command" and a["target"] == "robot:sim-2"
               and a["username"] == "thera" for a in audit)
