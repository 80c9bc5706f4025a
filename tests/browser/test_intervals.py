"""How sure the estimate is, in chromium against the real stack: the live and review plots
draw the 95 % interval as a band, the proven range lighter around it, and shade the spans
where the joint is held by friction (the simulated robot's joint sticks at every turn, even
at a tenth of the thesis's friction), with the legend in plain words, and the per-phase
tables show the observable share. Screenshots go to test-artifacts/ (live-intervals.png,
review-intervals.png).

Waits are on page state with generous timeouts, never for a fixed time.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from tests.browser._stack import (
    ARTIFACTS,
    CHROMIUM,
    ROOT,
    api_get,
    api_token,
    launch,
    login,
    running_stack,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

WAIT_S = 60.0
HELD_TEXT = "held by friction: the ankle torque is only known within the band"
PROVEN_TEXT = "proven range (joint held: what the robot's data prove)"
STATE: dict = {}


@pytest.fixture(scope="module")
def browser_ctx():
    """A stack of its own (its data folder is needed to record a session) and chromium."""
    if not shutil.which(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is not installed (scripts/setup installs it)")
    if not (ROOT / "web" / "static" / "vendor" / "live.js").exists():
        pytest.skip("the dashboard bundle is not built: cd web && npm ci && npm run build")
    from playwright.sync_api import sync_playwright

    with running_stack(log_name="stack-intervals.log") as (base, data_dir), \
            sync_playwright() as p:
        browser = launch(p)
        ctx = browser.new_context(viewport={"width": 1500, "height": 1100})
        ctx.set_default_timeout(60_000)
        ctx.set_default_navigation_timeout(60_000)
        yield {"ctx": ctx, "base": base, "data_dir": data_dir}
        ctx.close()
        browser.close()


def _wait(page, expr: str, timeout_s: float = WAIT_S):
    # a function, not an expression: the pages' CSP forbids eval of a string predicate
    # (and false while the page's script has not set window.__talus up yet)
    fn = f"() => {{ try {{ return ({expr}); }} catch {{ return false; }} }}"
    page.wait_for_function(fn, timeout=timeout_s * 1000, polling=100)
    return page.evaluate(fn)


def _sample_time_passes(page, seconds: float) -> None:
    now = "(window.__talus.state && window.__talus.state.last_t_s)"
    t = _wait(page, now)
    _wait(page, f"{now} >= {t + seconds}")


def _check_band_and_shade(page) -> None:
    """The band has width, held spans are drawn on both torque plots, the legend says so
    (the 95 % interval, the proven range around it, the held spans)."""
    _wait(page, "window.__talus.bandPoints > 20")
    _wait(page, "window.__talus.heldSpans >= 1")
    _wait(page, "window.__talus.heldDrawn.ankle >= 1 && window.__talus.heldDrawn.parts >= 1")
    legend = page.inner_text("#band-legend")
    assert HELD_TEXT in legend and "95 % interval" in legend and PROVEN_TEXT in legend
    assert page.is_visible("#band-legend .swatch.held")
    assert page.is_visible("#band-legend .swatch.proven")


def test_live_plot_draws_the_band_and_the_held_spans(browser_ctx):
    page = browser_ctx["ctx"].new_page()
    login(page, browser_ctx["base"], next_path="/live/sim-1?view3d=0")
    _wait(page, "window.__talus.connected === true && window.__talus.frames > 20")
    _check_band_and_shade(page)
    heads = page.evaluate("[...document.querySelectorAll('#metrics th')].map(h => h.textContent)")
    assert "Observable (%)" in heads and "95 % coverage (%)" in heads
    STATE["page"] = page


def _record_simulated_session(data_dir, subject_id: int) -> int:
    """A completed session in the stack's store: the thesis's mock-up test 1 at the thesis's
    friction (its joint sticks at every turn), estimated by ``kalman`` with its intervals,
    recorded as the worker records (sessions.recorder), with two phases."""
    from estimation.estimators import estimate_batch
    from estimation.sim import run_protocol
    from server.live.frames.intervals_adapter import interval_fields, stiffness_se_nm_per_rad
    from sessions.chunks import ESTIMATE_CHANNELS
    from sessions.store import open_store

    run = run_protocol("mockup-test1", seed=3)
    c, profile = run.columns, run.profile
    out = estimate_batch("kalman", profile, c["theta_rad"], c["theta_dot_rad_s"],
                         c["tau_robot_nm"])
    iv = interval_fields(out, c["theta_rad"], profile.stiffness_nm_per_rad,
                         stiffness_se_nm_per_rad(profile))      # what the worker stores
    est = {name: getattr(iv, name) for name in ESTIMATE_CHANNELS}
    samples = {k: c[k] for k in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm",
                                 "theta_ref_rad", "tau_ext_nm")}
    store = open_store(data_dir=data_dir)
    try:
        sess = store.start_session(subject_id, "sim-review", "kalman", {})
        store.add_phase(sess["id"], "passive", 0.0)
        with store.recorder(sess["id"]) as rec:
            for i in range(0, c["t_s"].size, 2000):
                sl = slice(i, i + 2000)
                rec.append(np.arange(i, min(i + 2000, c["t_s"].size)),
                           {k: v[sl] for k, v in samples.items()},
                           {k: v[sl] for k, v in est.items()})
        store.add_phase(sess["id"], "active-1", 6.0)
        store.stop_session(sess["id"])
        return sess["id"]
    finally:
        store.close()


def test_live_phase_shows_its_observable_share(browser_ctx):
    page = STATE["page"]
    # the live page's phase button: the live phase metrics start from here
    page.click("button[data-phase=passive]")
    _wait(page, "window.__talus.state.phases.length >= 1")
    _sample_time_passes(page, 2.0)
    # the live phase row has an observable share (a number, not the dash)
    share = _wait(page, "(() => { const r = document.querySelector('#metrics tbody tr');"
                        " const c = r && r.children[4]; return c && c.textContent !== '—'"
                        " && c.textContent; })()")
    assert 0 <= float(share) <= 100
    page.screenshot(path=str(ARTIFACTS / "live-intervals.png"), full_page=True)
    page.close()


def test_review_draws_the_stored_band_and_held_spans(browser_ctx):
    base = browser_ctx["base"]
    token = api_token(base)
    subject = next(s for s in api_get(base, "/subjects", token) if s["code"] == "SIM-01")
    sid = _record_simulated_session(browser_ctx["data_dir"], subject["id"])
    # the stored metrics carry the observable share and, with the simulator's truth as the
    # load cell, the interval's coverage
    detail = api_get(base, f"/sessions/{sid}", token)
    passive = next(m for m in detail["metrics"] if m["label"] == "passive")
    assert 0.0 <= passive["observable_share"] < 1.0
    assert 0.0 <= passive["coverage_95"] <= 1.0

    review = browser_ctx["ctx"].new_page()
    review.goto(f"{base}/sessions/{sid}")
    _wait(review, "window.__talus.loads >= 1")
    _check_band_and_shade(review)
    # the stored proven range shows beyond the interval where the joint was held after a
    # break-away measured the torque (a third of this session's samples)
    _wait(review, "window.__talus.provenPoints > 20")
    cell = _wait(review, "(() => { const r = [...document.querySelectorAll('#metrics tbody tr')]"
                         ".find(r => r.children[0].textContent === 'passive');"
                         " return r && r.children[7].textContent; })()")
    assert cell != "—" and 0 <= float(cell) < 100
    review.screenshot(path=str(ARTIFACTS / "review-intervals.png"), full_page=True)
    review.close()
