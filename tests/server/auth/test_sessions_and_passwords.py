"""Sessions and passwords: tokens die on logout and on disable (enable does not revive
them); the password policy (NIST SP 800-63B) and the change-password route and page."""

from __future__ import annotations

import pytest

from server.auth.passwords import PasswordPolicyError, check_password, common_passwords
from tests.support.secure_app import PASSWORD, actions, token


def _me(client, t: str) -> int:
    return client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {t}"}).status_code


def _login(client, username, password):
    return client.post("/api/v1/auth/token", data={"username": username, "password": password})


def test_logout_revokes_the_token(client, users):
    t = _login(client, "therapist-1", PASSWORD).json()["access_token"]
    other = _login(client, "therapist-1", PASSWORD).json()["access_token"]
    assert _me(client, t) == 200
    r = client.post("/api/v1/auth/logout", json={"token": t},
                    headers={"Authorization": f"Bearer {t}"})
    assert r.status_code == 204
    assert _me(client, t) == 401 and _me(client, other) == 401   # logged out everywhere
    assert _me(client, _login(client, "therapist-1", PASSWORD).json()["access_token"]) == 200


def test_logout_of_someone_elses_token_changes_nothing(client, users, settings):
    theirs = token(settings, users["therapist"])
    mine = token(settings, users["clinician"])
    r = client.post("/api/v1/auth/logout", json={"token": theirs},
                    headers={"Authorization": f"Bearer {mine}"})
    assert r.status_code == 204 and _me(client, theirs) == 200
    r = client.post("/api/v1/auth/logout", json={"token": "garbage"},
                    headers={"Authorization": f"Bearer {mine}"})
    assert r.status_code == 204 and _me(client, mine) == 200


def test_the_dashboard_logout_revokes_the_cookie_token(client, as_cookie):
    t = as_cookie("clinician")
    assert client.get("/sessions", follow_redirects=False).status_code == 200
    assert client.post("/web/logout").status_code == 200
    client.cookies.set("talus_session", t)            # a copied cookie is dead too
    assert client.get("/sessions", follow_redirects=False).status_code == 303
    assert _me(client, t) == 401


def test_disable_then_enable_does_not_revive_old_tokens(client, auth, users, settings):
    t = token(settings, users["clinician"])
    uid = users["clinician"]["id"]
    assert client.post(f"/api/v1/users/{uid}/disable", headers=auth["admin"]).status_code == 200
    assert client.post(f"/api/v1/users/{uid}/enable", headers=auth["admin"]).status_code == 200
    assert _me(client, t) == 401
    assert _me(client, _login(client, "clinician-1", PASSWORD).json()["access_token"]) == 200


@pytest.mark.parametrize("password,why", [
    ("short", "at least 8"), (" " * 8, "only spaces"), ("\t \n\u3000    ", "only spaces"),
    ("clinician-1", "username"), ("CLINICIAN-1", "username"),
    ("password123", "common"), ("Iloveyou1", "common"), ("qwertyuiop", "common")])
def test_the_policy_refuses(password, why):
    with pytest.raises(PasswordPolicyError, match=why):
        check_password(password, "clinician-1")


def test_the_policy_accepts_long_unusual_passwords():
    assert len(common_passwords()) == 30000
    for ok in ("correct horse battery", "ankle-rehab-2026!", "ümlaut passwörter"):
        assert check_password(ok, "clinician-1") == ok


def test_creating_a_user_with_a_breached_password_is_a_422(client, auth):
    r = client.post("/api/v1/users", json={"username": "newbie", "password": "password123",
                                           "role": "clinician"}, headers=auth["admin"])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "password"
    r = client.post("/api/v1/users", json={"username": "newbie", "password": "granite orbit ledger",
                                           "role": "clinician"}, headers=auth["admin"])
    assert r.status_code == 201
    r = client.post("/api/v1/users", json={"username": "newbie2", "password": " " * 8,
                                           "role": "clinician"}, headers=auth["admin"])
    assert r.status_code == 422


def test_change_password(client, users, store):
    t = _login(client, "therapist-1", PASSWORD).json()["access_token"]
    h = {"Authorization": f"Bearer {t}"}
    wrong = client.post("/api/v1/auth/password", headers=h,
                        json={"current_password": "not-it", "new_password": "a new phrase"})
    assert wrong.status_code == 403
    weak = client.post("/api/v1/auth/password", headers=h,
                       json={"current_password": PASSWORD, "new_password": "iloveyou"})
    assert weak.status_code == 422 and weak.json()["detail"][0]["loc"][-1] == "new_password"
    ok = client.post("/api/v1/auth/password", headers=h,
                     json={"current_password": PASSWORD, "new_password": "a new phrase"})
    assert ok.status_code == 200
    assert _me(client, t) == 401 and _me(client, ok.json()["access_token"]) == 200
    assert _login(client, "therapist-1", PASSWORD).status_code == 401
    assert _login(client, "therapist-1", "a new phrase").status_code == 200
    assert actions(store, "password")


def test_the_account_page_is_behind_the_login(client, as_cookie):
    assert client.get("/account", follow_redirects=False).status_code == 303
    as_cookie("clinician")
    r = client.get("/account")
    assert r.status_code == 200 and "/static/vendor/account.js" in r.text


def test_token_version_survives_the_migration(store, users):
    assert store.token_version(users["admin"]["id"]) == 0
    assert store.revoke_tokens(users["admin"]["id"]) == 1
    assert store.get_user(users["admin"]["id"])["token_version"] == 1
