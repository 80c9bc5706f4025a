"""The throttle over every address (a guesser with many addresses is slowed per account),
a per-address budget that slows a guesser behind a NAT without locking its other users
out, and the same throttle on a wrong current password in ``POST /auth/password``."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from tests.support.secure_app import PASSWORD, actions, build_app, make_settings


def _client(app, address: str) -> TestClient:
    return TestClient(app, base_url="http://testserver", client=(address, 40000))


def _login(c, username, password):
    return c.post("/api/v1/auth/token", data={"username": username, "password": password})


@pytest.mark.slow   # a hundred logins, each an argon2 check
def test_guesses_spread_over_thirty_addresses_are_slowed(store, users):
    # a long first delay, so that the slowed state outlasts a slow machine
    app = build_app(store, make_settings(login_user_threshold=5, login_ip_threshold=50,
                                         login_account_threshold=20, login_base_delay_s=120))
    office = _client(app, "10.0.0.5")
    assert _login(office, "admin-1", PASSWORD).status_code == 200    # a known address
    codes = [_login(_client(app, f"203.0.113.{a}"), "admin-1", f"guess-{a}-{i}").status_code
             for i in range(4) for a in range(1, 31)]                # 120 guesses, 4 each
    assert codes.count(401) == 20 and codes.count(429) == 100        # checked: 20 of 120
    # the real admin at their usual address is not locked out; a new address is slowed
    assert _login(office, "admin-1", PASSWORD).status_code == 200
    fresh = _login(_client(app, "192.0.2.200"), "admin-1", PASSWORD)
    assert fresh.status_code == 429 and int(fresh.headers["retry-after"]) >= 1
    assert len(actions(store, "login-refused")) == 101


@pytest.mark.slow   # a hundred logins, each an argon2 check
def test_a_guesser_behind_a_nat_does_not_lock_out_its_other_users(store, users):
    app = build_app(store, make_settings(login_user_threshold=5, login_ip_threshold=50,
                                         login_base_delay_s=120))
    nat = _client(app, "198.51.100.7")
    codes = [_login(nat, f"user{i}", "wrong-guess-x").status_code for i in range(50)]
    assert codes == [401] * 50
    # a request per period from the guesser: each new name is slowed after one failure
    for i in range(5):
        assert _login(nat, f"more{i}", "wrong-guess-x").status_code == 401
        assert _login(nat, f"more{i}", "wrong-guess-y").status_code == 429
        # everyone else behind the address, never seen there before, still logs in
        for role in ("therapist", "clinician"):
            assert _login(nat, f"{role}-1", PASSWORD).status_code == 200


def test_wrong_current_passwords_are_throttled(store, users):
    # a long first delay, so that the slowed state outlasts a slow machine (as above)
    settings = make_settings(login_base_delay_s=120)
    client = TestClient(build_app(store, settings), base_url="http://testserver")
    t = _login(client, "therapist-1", PASSWORD).json()["access_token"]
    h = {"Authorization": f"Bearer {t}"}

    def change(current):
        return client.post("/api/v1/auth/password", headers=h,
                           json={"current_password": current,
                                 "new_password": "granite orbit ledger"})
    threshold = settings.login_user_threshold
    assert [change(f"guess-{i}").status_code for i in range(threshold)] == [403] * threshold
    slowed = change(PASSWORD)                        # refused unchecked, even the right one
    assert slowed.status_code == 429 and int(slowed.headers["retry-after"]) >= 1
    codes = [change(f"more-{i}").status_code for i in range(45)]
    assert codes == [429] * 45                       # 50 guesses: only the first few checked
    assert _login(client, "therapist-1", PASSWORD).status_code == 200  # not a lockout
    refused = actions(store, "password-refused")
    assert len(refused) == threshold + 46
