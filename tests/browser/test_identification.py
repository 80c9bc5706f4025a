"""The subject page's identified K and B chart in a real browser on the stack:
a subject given an identified profile version through the API (the reference ankle
recording) gets one uPlot per parameter with its error bar series, and no script error."""

from __future__ import annotations

import uuid

import httpx

from tests.browser._stack import api_token, login
from tests.support.jobs import follow
from tests.support.store import EXAMPLE_SUBJECT


def _wait(page, js: str, timeout: float = 60_000) -> None:
    # polled on a timer, as tests/browser/test_dashboard.py does
    page.wait_for_function(js, timeout=timeout, polling=100)


def test_subject_page_plots_identified_k_and_b(browser_ctx, recordings_dir):
    base = browser_ctx["base"]
    headers = {"Authorization": f"Bearer {api_token(base)}"}
    with httpx.Client(base_url=base + "/api/v1", headers=headers, timeout=120) as api:
        r = api.post("/subjects", json={**EXAMPLE_SUBJECT, "code": f"ID-{uuid.uuid4().hex[:6]}"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
        r = api.post(f"/subjects/{sid}/profiles/identify",
                     data={"robot_id": "sim-1", "kind": "impedance", "kv_nm_per_rad": "5"},
                     files={"file": ("kv5.csv.gz", raw, "application/gzip")})
        job = follow(api, r, {})                 # 202: identified in the background
        assert job["state"] == "done", job
    page = browser_ctx["ctx"].new_page()
    login(page, base, next_path=f"/subjects/{sid}")
    _wait(page, "() => window.__talus && window.__talus.identified !== null")
    assert page.evaluate("window.__talus.identified") == 1
    assert page.evaluate("document.querySelectorAll('#identified .uplot').length") == 2
    text = page.inner_text("#identified")
    assert "Stiffness K" in text and "Damping B" in text
    assert "offline" in text and "online" in text          # the two series' legends
    assert not [e for e in browser_ctx["errors"] if "identif" in e.lower()]
    page.close()


def test_the_subject_page_uploads_follows_the_job_and_shows_its_end(browser_ctx,
                                                                    recordings_dir, tmp_path):
    """The subject page's upload form: the job's stage and progress while it runs, then the
    new version in the identified chart; a file that is not a recording ends with the
    job's error on the page."""
    base = browser_ctx["base"]
    headers = {"Authorization": f"Bearer {api_token(base)}"}
    with httpx.Client(base_url=base + "/api/v1", headers=headers, timeout=120) as api:
        r = api.post("/subjects", json={**EXAMPLE_SUBJECT, "code": f"UP-{uuid.uuid4().hex[:6]}"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
    page = browser_ctx["ctx"].new_page()
    login(page, base, next_path=f"/subjects/{sid}")
    _wait(page, "() => window.__talus && window.__talus.identified !== null")
    assert page.evaluate("window.__talus.identified") == 0
    page.set_input_files("#identify-file", str(recordings_dir / "ankle-identification-kv5.csv.gz"))
    page.fill("#identify-robot", "sim-1")
    page.fill("#identify-kv", "5")
    page.click("#identify-submit")
    _wait(page, "() => window.__talus.job && ['done', 'failed', 'refused']"
                ".includes(window.__talus.job.state)")
    job = page.evaluate("window.__talus.job")
    assert job["state"] == "done", job
    assert job["progress"] == 1 and job["profile"]["version"] == 1
    _wait(page, "() => window.__talus.identified === 1")
    assert page.inner_text("#identify-status") == "Done: profile version 1 on sim-1"
    assert page.evaluate("document.querySelector('#identify-progress').value") == 1
    assert page.is_hidden("#identify-error")
    # a file that is not a recording: accepted (202), and the job's error is shown
    bad = tmp_path / "notes.txt"
    bad.write_text("just some notes\n")
    page.set_input_files("#identify-file", str(bad))
    page.click("#identify-submit")
    _wait(page, "() => window.__talus.job && window.__talus.job.state === 'failed'")
    error = page.inner_text("#identify-error")
    assert error.startswith("file: ") and "'t_s' is missing" in error, error
    assert page.inner_text("#identify-status").startswith("Failed: file: ")
    assert page.evaluate("window.__talus.identified") == 1      # nothing new stored
    assert not [e for e in browser_ctx["errors"] if "identif" in e.lower()]
    page.close()
