"""The daily robot check on the streaming simulated robot sim-1, started by the robot page's
"Run on the robot" button in Debian's chromium against the real stack (under the pages'
CSP): its phases show as progress and the new version (source robot) appears in the
history; through the API, the run refuses a second start, and the stored version reads
the robot's true friction each way and its gravity torque, and leaves the robot idle.

One run serves both the page and the API's figures: a check on the robot takes most of a
minute of the simulated robot's time, and two of them cost the suite two minutes."""

from __future__ import annotations

import json
import threading
import time
import urllib.error

import pytest

from tests.browser._stack import ARTIFACTS, api_get, api_post, api_token, login


def test_run_on_the_robot_shows_progress_then_the_new_version(browser_ctx):
    from estimation.identify.robot_check import default_robot_profile, gravity_of
    from estimation.sim.plant import THESIS_FRICTION
    from server.cli.stack import FRICTION_SCALE, SIM_ROBOT

    base = browser_ctx["base"]
    token = api_token(base)
    # the robot takes commands once its controller is up (a start before that is a 409)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if api_get(base, f"/robots/{SIM_ROBOT}/controller", token)["accepts_commands"]:
                break
        except urllib.error.HTTPError:               # no controller state yet
            pass
        time.sleep(0.5)
    seen: set[str] = set()                         # the run's phases, as the API reports them
    done = threading.Event()
    strict = browser_ctx["ctx"].browser.new_context()
    strict.set_default_timeout(150_000)
    try:
        page = strict.new_page()
        messages: list[str] = []
        page.on("console", lambda m: messages.append(m.text))
        login(page, base, next_path=f"/robots/{SIM_ROBOT}")
        page.wait_for_selector("#run-on-robot:not([disabled])")
        with page.expect_response(lambda r: r.url.endswith(f"/robots/{SIM_ROBOT}/checks")
                                  and r.request.method == "POST") as started:
            page.click("#run-on-robot")
        assert started.value.status == 202
        got = started.value.json()
        assert got["status"] == "running" and got["phase"] == "park-low"
        assert got["ramp_nm_per_s"] == pytest.approx(
            (THESIS_FRICTION.static_nm * FRICTION_SCALE + 0.125) / 0.8, abs=0.01)
        # a second start while it runs is refused
        again, msg = api_post(base, f"/robots/{SIM_ROBOT}/checks", token, {"on_robot": True})
        assert again == 409 and "already runs" in msg["detail"]

        def follow() -> None:
            while not done.is_set():
                run = api_get(base, f"/robots/{SIM_ROBOT}/checks/run", token)
                seen.add(run["phase"])
                if run["status"] in ("done", "failed"):
                    return
                time.sleep(0.5)

        follower = threading.Thread(target=follow, daemon=True)
        follower.start()
        page.wait_for_selector("#run-progress:not([hidden])")
        page.wait_for_selector("#run-status:has-text('friction ramp')")
        page.wait_for_selector("#run-status:has-text('done: version 1')")
        row = page.locator("#check-history tbody tr[data-version='1']")
        assert row.locator("td").nth(2).inner_text() == "robot"
        assert "in dorsiflexion" in page.inner_text("#latest-friction")
        assert not [m for m in messages if "Content Security Policy" in m]
    finally:
        done.set()
        strict.close()
    follower.join(timeout=10)
    assert {"ramp-up", "ramp-down", "sweep"} <= seen, seen
    run = api_get(base, f"/robots/{SIM_ROBOT}/checks/run", token)
    assert run["status"] == "done", run
    checks = api_get(base, f"/robots/{SIM_ROBOT}/checks", token)
    assert checks[-1]["source"] == "robot" and checks[-1]["id"] == run["check"]["id"]
    result = checks[-1]["result"]
    (ARTIFACTS / "robot-check-stack.json").write_text(json.dumps(checks[-1], indent=1))
    for way in ("+", "-"):
        f = result["friction"][way]
        assert f["coulomb_nm"] == pytest.approx(
            THESIS_FRICTION.coulomb_nm * FRICTION_SCALE, rel=0.05), way
        assert f["static_nm"] == pytest.approx(
            THESIS_FRICTION.static_nm * FRICTION_SCALE, rel=0.05), way
    assert result["gravity_torque_nm"] == pytest.approx(
        gravity_of(default_robot_profile()), abs=0.1)
    # the robot went back to its subject, idle
    state = api_get(base, f"/robots/{SIM_ROBOT}/controller", token)
    assert state["mode"] == "idle" and state["protocol"] is None
    audit = api_get(base, "/audit?action=robot_check_start", token)
    assert any(a["target"] == f"robot:{SIM_ROBOT}" for a in audit)
