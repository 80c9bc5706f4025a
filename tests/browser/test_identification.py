"""The subject page's identified K and B chart (issue 12) in a real browser on the stack:
a subject given an identified profile version through the API (the reference ankle
recording) gets one uPlot per parameter with its error bar series, and no script error."""

from __future__ import annotations

import uuid

import httpx

from tests.browser._stack import api_token, login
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
        assert r.status_code == 201, r.text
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
