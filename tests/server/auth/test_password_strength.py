"""Passwords by a strength estimate: repeats, sequences, a dictionary word with a digit and
the user's own name with a digit are refused (they passed the length and breached-list
rules), through the API and for the first admin of ``talus serve`` and ``--simulate``."""

from __future__ import annotations

import pytest

from server.auth.passwords import MAX_CHARS, PasswordPolicyError, check_password
from tests.support.secure_app import PASSWORD

WEAK = ["aaaaaaaa", "abcdefgh", "talus123", "clinician-17", "Clinician-12!", "password",
        "12345678a", "qwertyui"]


@pytest.mark.parametrize("weak", WEAK)
def test_weak_passwords_are_refused(weak):
    with pytest.raises(PasswordPolicyError, match="easy to guess|username|common"):
        check_password(weak, "clinician-1")


def test_the_username_inside_the_password_is_refused():
    with pytest.raises(PasswordPolicyError, match="username"):
        check_password("therapist-1 runs daily", "therapist-1")
    # a name too short to mean anything is refused only as the whole password
    assert check_password("granite orbit ledger", "or")


def test_strong_passwords_pass_and_the_estimate_is_cheap(monkeypatch):
    import zxcvbn

    from server.auth.passwords import SCORED_CHARS, strength
    for ok in (PASSWORD, "granite orbit ledger", "ankle-rehab-2026!", "ümlaut passwörter"):
        assert strength(ok, "clinician-1") >= 3
        assert check_password(ok, "clinician-1") == ok
    # the longest allowed password is rated on its prefix: zxcvbn's cost grows with the
    # length (1.2 s for 256 characters), so it never sees more than SCORED_CHARS of them
    seen, real = [], zxcvbn.zxcvbn
    monkeypatch.setattr(zxcvbn, "zxcvbn", lambda pw, **kw: seen.append(len(pw)) or real(pw, **kw))
    with pytest.raises(PasswordPolicyError):
        check_password("ab" * (MAX_CHARS // 2), "x1")
    assert seen and max(seen) <= SCORED_CHARS < MAX_CHARS


def test_the_api_refuses_weak_passwords(client, auth):
    for weak in ("aaaaaaaa", "abcdefgh", "talus123", "newbie7x"):
        r = client.post("/api/v1/users", json={"username": "newbie", "password": weak,
                                               "role": "clinician"}, headers=auth["admin"])
        assert r.status_code == 422, weak
        assert r.json()["detail"][0]["loc"][-1] == "password"


def test_simulate_refuses_a_weak_first_admin(store, monkeypatch):
    from server.cli import stack
    monkeypatch.setenv("TALUS_ADMIN_PASSWORD", "password")
    with pytest.raises(SystemExit, match="TALUS_ADMIN_PASSWORD"):
        stack.ensure_accounts(store, simulate=False)
    assert store.user_count() == 0
    monkeypatch.setenv("TALUS_ADMIN_PASSWORD", "admin2026")
    with pytest.raises(SystemExit):
        stack.ensure_accounts(store, simulate=False)
    monkeypatch.setenv("TALUS_ADMIN_PASSWORD", PASSWORD)
    stack.ensure_accounts(store, simulate=False)
    assert store.user_credentials("admin") is not None


def test_serve_refuses_a_weak_first_admin(store, monkeypatch):
    from server.cli.commands import serve
    monkeypatch.setenv("TALUS_ADMIN_PASSWORD", "talus123")
    with pytest.raises(SystemExit, match="admin password"):
        serve._first_admin(store)
    assert store.user_count() == 0
