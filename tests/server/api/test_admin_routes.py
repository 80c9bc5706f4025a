"""What the admin pages call: change a role, reset a password, the last admin kept, and
the audit log filtered by user, action, subject and time, as JSON and CSV."""

from __future__ import annotations

import csv
import io
from datetime import UTC, datetime, timedelta

from tests.support.passwords import hashed
from tests.support.store import EXAMPLE_SUBJECT

PW = "a long enough phrase 16"


def _login(client, username, password):
    return client.post("/api/v1/auth/token", data={"username": username, "password": password})


def test_role_change_applies_to_the_next_request(client, auth, store, new_code):
    name = new_code("role")
    u = store.create_user(name, hashed(PW), "clinician")
    tok = {"Authorization": f"Bearer {_login(client, name, PW).json()['access_token']}"}
    assert client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("R")},
                       headers=tok).status_code == 403
    r = client.patch(f"/api/v1/users/{u['id']}", json={"role": "therapist"}, headers=auth["admin"])
    assert r.status_code == 200 and r.json()["role"] == "therapist"
    assert client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("R")},
                       headers=tok).status_code == 201
    assert client.patch(f"/api/v1/users/{u['id']}", json={"role": "boss"},
                        headers=auth["admin"]).status_code == 422
    assert client.patch("/api/v1/users/987654", json={"role": "admin"},
                        headers=auth["admin"]).status_code == 404
    entries = client.get("/api/v1/audit", params={"action": "role"}, headers=auth["admin"]).json()
    assert entries[0]["target"] == f"user:{u['id']}"
    assert entries[0]["detail"] == {"role": "therapist", "was": "clinician"}


def test_an_admin_keeps_their_own_role_and_the_last_admin_stays(client, auth, users):
    me = users["admin"]["id"]
    r = client.patch(f"/api/v1/users/{me}", json={"role": "clinician"}, headers=auth["admin"])
    assert r.status_code == 409
    # in a store of its own: the last enabled admin can be neither demoted nor disabled
    import pytest

    from sessions.errors import Conflict
    from tests.support.store import temporary_store
    with temporary_store(recover=False) as st:
        a = st.create_user("a1", hashed(PW), "admin")
        b = st.create_user("a2", hashed(PW), "admin")
        assert st.set_user_role(b["id"], "clinician")["role"] == "clinician"
        with pytest.raises(Conflict, match="last enabled admin"):
            st.set_user_role(a["id"], "therapist")
        with pytest.raises(Conflict, match="last enabled admin"):
            st.set_user_disabled(a["id"], True)
        st.set_user_role(b["id"], "admin")
        assert st.set_user_disabled(a["id"], True)["disabled"] is True


def test_password_reset_revokes_the_old_one(client, auth, store, new_code):
    name = new_code("pw")
    u = store.create_user(name, hashed(PW), "clinician")
    old = {"Authorization": f"Bearer {_login(client, name, PW).json()['access_token']}"}
    assert client.get("/api/v1/auth/me", headers=old).status_code == 200
    r = client.post(f"/api/v1/users/{u['id']}/password", json={"password": name},
                    headers=auth["admin"])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "password"
    new = "another long phrase 16"
    r = client.post(f"/api/v1/users/{u['id']}/password", json={"password": new},
                    headers=auth["admin"])
    assert r.status_code == 200
    assert _login(client, name, PW).status_code == 401
    assert _login(client, name, new).status_code == 200
    assert client.get("/api/v1/auth/me", headers=old).status_code == 401   # revoked
    assert client.post(f"/api/v1/users/{u['id']}/password", json={"password": new},
                       headers=auth["therapist"]).status_code == 403


def test_audit_filters_and_csv(client, auth, store, new_code):
    c = auth["clinician"]
    sid = store.create_subject({**EXAMPLE_SUBJECT, "code": new_code("AUD")})["id"]
    other = store.create_subject({**EXAMPLE_SUBJECT, "code": new_code("AUD")})["id"]
    sess = store.start_session(sid, new_code("robot-aud-"), "kalman", {})
    store.stop_session(sess["id"])
    client.get(f"/api/v1/subjects/{sid}", headers=c)
    client.get(f"/api/v1/sessions/{sess['id']}", headers=c)
    client.get(f"/api/v1/subjects/{other}", headers=c)
    a = auth["admin"]
    rows = client.get("/api/v1/audit", params={"subject_id": sid}, headers=a).json()
    targets = {r["target"] for r in rows}
    assert {f"subject:{sid}", f"session:{sess['id']}"} <= targets
    assert f"subject:{other}" not in targets
    rows = client.get("/api/v1/audit", params={"username": "clinician-1", "action": "read",
                                               "subject_id": sid}, headers=a).json()
    assert rows and all(r["username"] == "clinician-1" and r["action"] == "read" for r in rows)
    later = (datetime.now(UTC) + timedelta(days=1)).isoformat()
    assert client.get("/api/v1/audit", params={"since": later}, headers=a).json() == []
    earlier = (datetime.now(UTC) - timedelta(days=1)).isoformat()
    assert client.get("/api/v1/audit", params={"until": earlier, "subject_id": sid},
                      headers=a).json() == []
    r = client.get("/api/v1/audit", params={"subject_id": sid, "format": "csv"}, headers=a)
    assert r.headers["content-type"].startswith("text/csv")
    got = list(csv.DictReader(io.StringIO(r.text)))
    assert list(got[0]) == ["id", "at", "user_id", "username", "action", "target", "detail"]
    assert {g["target"] for g in got} == targets
    assert client.get("/api/v1/audit", params={"format": "csv"}, headers=c).status_code == 403
