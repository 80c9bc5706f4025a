"""A completed session is read-only: no new mark, alert or phase joins it (a clear 409),
while a live session takes them; an amendment is a separate, audited record."""

from __future__ import annotations

import pytest

from sessions.errors import Conflict
from tests.support.secure_app import *  # noqa: F403  (fixtures: a fresh app per test)


def _mark(client, auth, sid, kind="mark"):
    return client.post(f"/api/v1/sessions/{sid}/marks", headers=auth["therapist"],
                       json={"kind": kind, "t_s": 1.0, "label": "late"})


def test_marks_and_alerts_stop_with_the_session(client, auth, store, session):
    sid = session["id"]
    assert _mark(client, auth, sid).status_code == 201                   # live: taken
    assert client.post(f"/api/v1/sessions/{sid}/stop",
                       headers=auth["therapist"]).status_code == 200
    before = store.get_session(sid)["events"]
    for kind in ("mark", "alert", "note"):
        r = _mark(client, auth, sid, kind)
        assert r.status_code == 409, (kind, r.text)
        assert "read-only" in r.json()["detail"]
    with pytest.raises(Conflict, match="read-only"):                     # the worker's path
        store.add_event(sid, "alert", 2.0, {"rule": "torque"})
    r = client.post(f"/api/v1/sessions/{sid}/phases", headers=auth["therapist"],
                    json={"mode": "active-1", "t_s": 3.0})
    assert r.status_code == 409 and "read-only" in r.json()["detail"]
    assert store.get_session(sid)["events"] == before                   # nothing joined


def test_an_amendment_is_a_separate_audited_record(client, auth, store, session):
    sid = session["id"]
    url = f"/api/v1/sessions/{sid}/amendments"
    body = {"text": "the second phase was active-2, not active-1", "t_s": 3.0}
    r = client.post(url, json=body, headers=auth["therapist"])
    assert r.status_code == 409 and "marks" in r.json()["detail"]      # live: use marks
    client.post(f"/api/v1/sessions/{sid}/stop", headers=auth["therapist"])
    before = store.get_session(sid)
    assert client.post(url, json=body, headers=auth["clinician"]).status_code == 403
    r = client.post(url, json=body, headers=auth["therapist"])
    assert r.status_code == 201, r.text
    amendment = r.json()
    assert amendment["kind"] == "amendment" and amendment["payload"]["text"] == body["text"]
    after = store.get_session(sid)
    assert after["phases"] == before["phases"] and after["metrics"] == before["metrics"]
    new = [e for e in after["events"] if e not in before["events"]]
    assert [e["id"] for e in new] == [amendment["id"]]                # nothing else changed
    amend = [e for e in store.audit_entries(1000) if e["action"] == "amend"]
    assert len(amend) == 1 and amend[0]["username"] == "therapist-1"
    assert amend[0]["detail"]["event"] == amendment["id"]
    assert client.post(url, json={"text": "   "}, headers=auth["therapist"]).status_code == 422
