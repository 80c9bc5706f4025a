"""Report PDFs: at most ``report_workers`` renders at once (one more is a 429 with
Retry-After at once), and a completed session's report rendered once and then served
from the cache (an edited subject renders afresh)."""

from __future__ import annotations

import threading
import time

import pytest

from tests.support.secure_app import build_app, make_settings, token
from tests.support.store import synthetic_stream


@pytest.fixture()
def completed(store, session):
    seq, smp, est = synthetic_stream(20_000)
    with store.recorder(session["id"]) as rec:
        for i in range(0, 20_000, 1000):
            rec.append(seq[i:i + 1000], {k: v[i:i + 1000] for k, v in smp.items()},
                       {k: v[i:i + 1000] for k, v in est.items()})
    store.stop_session(session["id"])
    return session


@pytest.fixture()
def one_slot(store, users):
    from fastapi.testclient import TestClient
    settings = make_settings(report_workers=1, report_retry_after_s=7)
    app = build_app(store, settings)
    auth = {r: {"Authorization": f"Bearer {token(settings, u)}"} for r, u in users.items()}
    with TestClient(app, base_url="http://testserver") as c:
        yield app, c, auth


def _burst(c, url: str, headers: dict, n: int) -> list:
    barrier = threading.Barrier(n)
    out: list = [None] * n

    def get(i):
        barrier.wait()
        out[i] = c.get(url, headers=headers)
    threads = [threading.Thread(target=get, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    return out


def test_a_burst_of_reports_is_bounded(one_slot, completed, store):
    app, c, auth = one_slot
    # a burst on a report not yet rendered
    url = f"/api/v1/subjects/{completed['subject_id']}/report"
    out = _burst(c, url, auth["clinician"], 8)
    codes = [r.status_code for r in out]
    busy = [r for r in out if r.status_code == 429]
    assert codes.count(200) >= 1 and busy, codes
    assert all(r.headers["retry-after"] == "7" for r in busy)
    gate = app.state.talus_report_gate
    # one slot: renders never overlapped; the refused ones never rendered
    assert gate.renders + gate.refused + gate.hits == 8 and gate.refused == len(busy)


def test_a_completed_sessions_report_is_rendered_once(one_slot, completed, store):
    app, c, auth = one_slot
    url = f"/api/v1/sessions/{completed['id']}/report"
    t0 = time.monotonic()
    first = c.get(url, headers=auth["clinician"])
    cold_s = time.monotonic() - t0
    assert first.status_code == 200 and first.content[:5] == b"%PDF-"
    t0 = time.monotonic()
    again = [c.get(url, headers=auth["therapist"]) for _ in range(5)]
    warm_s = (time.monotonic() - t0) / 5
    assert all(r.content == first.content for r in again)
    gate = app.state.talus_report_gate
    assert gate.renders == 1 and gate.hits == 5
    assert warm_s < cold_s                                 # measured, printed on failure
    exports = [e for e in store.audit_entries(1000) if e["action"] == "export"]
    assert len(exports) == 6                               # every download still audited
    # the subject's record changes: the report is rendered afresh
    c.patch(f"/api/v1/subjects/{completed['subject_id']}", json={"notes": "edited"},
            headers=auth["therapist"])
    assert c.get(url, headers=auth["clinician"]).status_code == 200
    assert gate.renders == 2
