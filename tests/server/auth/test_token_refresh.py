"""``POST /auth/refresh``: a valid token buys a new one with a fresh expiry, the account's
current role and the same login time, until ``session_max_hours`` after the password;
a revoked chain (logout) or a disabled account cannot refresh; each refresh is audited."""

from __future__ import annotations

import time

import jwt

from server.auth import security


def _bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _claims(token: str) -> dict:
    return jwt.decode(token, options={"verify_signature": False})


def test_a_refresh_keeps_the_login_time_and_extends_the_expiry(client, auth, store):
    old = auth["clinician"]["Authorization"].split()[1]
    r = client.post("/api/v1/auth/refresh", headers=auth["clinician"])
    assert r.status_code == 200, r.text
    new = r.json()["access_token"]
    a, b = _claims(old), _claims(new)
    assert b["auth_time"] == a.get("auth_time", a["iat"])
    assert b["exp"] >= a["exp"] and b["jti"] != a["jti"] and b["role"] == "clinician"
    assert client.get("/api/v1/subjects", headers=_bearer(new)).status_code == 200
    rows = store.audit_entries(5, action="refresh")
    assert rows and rows[0]["target"].startswith("user:")


def test_a_login_older_than_the_session_limit_cannot_refresh(client, settings, users):
    user = users["therapist"]
    began = int(time.time() - settings.session_max_hours * 3600 - 60)
    stale = security.create_token(settings, user["id"], "therapist",
                                  version=user.get("token_version", 0), auth_time=began)
    assert client.get("/api/v1/subjects", headers=_bearer(stale)).status_code == 200
    r = client.post("/api/v1/auth/refresh", headers=_bearer(stale))
    assert r.status_code == 401 and "log in again" in r.json()["detail"]


def test_a_logged_out_chain_or_a_disabled_account_cannot_refresh(client, auth, store, users):
    new = client.post("/api/v1/auth/refresh", headers=auth["therapist"]).json()["access_token"]
    old = auth["therapist"]["Authorization"].split()[1]
    assert client.post("/api/v1/auth/logout", json={"token": old},
                       headers=auth["therapist"]).status_code == 204
    assert client.post("/api/v1/auth/refresh", headers=_bearer(new)).status_code == 401
    assert client.post("/api/v1/auth/refresh", headers=auth["clinician"]).status_code == 200
    assert client.post(f"/api/v1/users/{users['clinician']['id']}/disable",
                       headers=auth["admin"]).status_code == 200
    assert client.post("/api/v1/auth/refresh", headers=auth["clinician"]).status_code == 401


def test_no_token_or_a_bad_one_cannot_refresh(client):
    assert client.post("/api/v1/auth/refresh").status_code == 401
    assert client.post("/api/v1/auth/refresh", headers=_bearer("x.y.z")).status_code == 401
