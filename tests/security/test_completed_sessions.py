"""A completed session is read-only: no new mark, alert or phase joins it (a clear 409),
while a live session takes them."""

from __future__ import annotations

import pytest

from sessions.errors import Conflict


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
