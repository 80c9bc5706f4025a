"""Every read, export, change, refused login (429 too) and live stream is in
the audit log, marks (an alert included) and GET /users too."""

from __future__ import annotations

from tests.support.secure_app import actions

# isort: split
from tests.support.secure_app import *  # noqa: F403  (fixtures: a fresh app per test)


def test_marks_and_alerts_are_audited(client, auth, session, store):
    url = f"/api/v1/sessions/{session['id']}/marks"
    for kind in ("mark", "alert", "note"):
        r = client.post(url, json={"t_s": 1.0, "label": f"a {kind}", "kind": kind},
                        headers=auth["therapist"])
        assert r.status_code == 201
    made = [e for e in actions(store, "create") if e["target"] == f"session:{session['id']}"]
    assert sorted(e["detail"]["kind"] for e in made) == ["alert", "mark", "note"]
    assert {e["username"] for e in made} == {"therapist-1"}


def test_reading_users_and_the_audit_log_is_audited(client, auth, store):
    assert client.get("/api/v1/users", headers=auth["admin"]).status_code == 200
    assert client.get("/api/v1/audit", headers=auth["admin"]).status_code == 200
    reads = {e["target"] for e in actions(store, "read") if e["username"] == "admin-1"}
    assert {"users", "audit"} <= reads


def test_refused_and_failed_logins_are_audited(client, users, store):
    for _ in range(4):
        client.post("/api/v1/auth/token", data={"username": "clinician-1",
                                                "password": "wrong-pw-1"})
    got = [e["action"] for e in actions(store) if e["target"] == "user:clinician-1"]
    assert got.count("login-failed") == 3 and got.count("login-refused") == 1


def test_every_audited_route_family_leaves_a_row(client, auth, session, store):
    sid, subj = session["id"], session["subject_id"]
    before = len(actions(store))
    for path in (f"/api/v1/sessions/{sid}", f"/api/v1/sessions/{sid}/samples",
                 f"/api/v1/subjects/{subj}", f"/api/v1/subjects/{subj}/progress?format=csv",
                 "/api/v1/sessions", "/api/v1/subjects", "/api/v1/auth/me"):
        assert client.get(path, headers=auth["clinician"]).status_code == 200, path
    assert len(actions(store)) - before == 7
