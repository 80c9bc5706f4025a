"""The login throttle slows a guesser per (user, address) and per address, never locks
the real user out of a clean address, and believes a forwarded address only from a
configured proxy."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import httpx
import pytest
from fastapi.testclient import TestClient

from tests.support.secure_app import PASSWORD, actions, build_app, make_settings


def _client(app, address: str) -> TestClient:
    return TestClient(app, base_url="http://testserver", client=(address, 40000))


def _login(c, username, password):
    return c.post("/api/v1/auth/token", data={"username": username, "password": password})


def test_a_guesser_does_not_lock_the_admin_out(users, store):
    # a long first delay, so that the slowed state outlasts a slow machine
    app = build_app(store, make_settings(login_user_threshold=3, login_base_delay_s=120))
    attacker, admin = _client(app, "203.0.113.9"), _client(app, "10.0.0.5")
    for _ in range(3):                                   # the threshold
        assert _login(attacker, "admin-1", "wrong-guess-x").status_code == 401
    slowed = _login(attacker, "admin-1", PASSWORD)       # refused unchecked, from there
    assert slowed.status_code == 429 and int(slowed.headers["retry-after"]) >= 1
    # one request per lock period from the attacker keeps nobody else out
    assert _login(admin, "admin-1", PASSWORD).status_code == 200
    assert _login(attacker, "admin-1", "wrong-guess-y").status_code == 429
    assert _login(admin, "admin-1", PASSWORD).status_code == 200
    refused = actions(store, "login-refused")
    assert refused and refused[0]["detail"]["ip"] == "203.0.113.9"   # 429s are audited


def test_rotating_usernames_spends_the_address_budget_without_locking_the_address(store,
                                                                                   users):
    app = build_app(store, make_settings(login_user_threshold=1000, login_ip_threshold=20,
                                         login_base_delay_s=120))
    c = _client(app, "198.51.100.7")
    codes = [_login(c, f"user{i}", "wrong-guess-x").status_code for i in range(20)]
    assert codes == [401] * 20
    # spent: a name is slowed from there after its first failure, not the whole address
    assert _login(c, "user-new", "wrong-guess-x").status_code == 401
    assert _login(c, "user-new", "wrong-guess-x").status_code == 429
    assert _login(c, "therapist-1", PASSWORD).status_code == 200     # a NAT's other user
    assert _login(_client(app, "198.51.100.8"), "therapist-1", PASSWORD).status_code == 200


def test_a_username_no_account_can_have_is_a_failed_login_not_a_500(store, users):
    # a NUL (PostgreSQL refuses it in text) or a control character in the username: 401,
    # throttled and audited under the escaped form, like any wrong name
    app = build_app(store, make_settings(login_user_threshold=2, login_base_delay_s=120))
    c = _client(app, "192.0.2.44")
    for name in ("ad\x00min", "admin-1\n", "\x00", "ad\x00min"):   # the threshold: 2
        assert _login(c, name, "wrong-guess-x").status_code == 401
    targets = [row["target"] for row in actions(store, "login-failed")]
    assert "user:ad\\x00min" in targets and "user:admin-1\\n" in targets
    assert _login(c, "ad\x00min", "wrong-guess-x").status_code == 429   # the pair's backoff
    assert _login(c, "admin-1", PASSWORD).status_code == 200             # the real name


def test_forwarded_for_is_believed_only_from_configured_proxies(store, users):
    fwd = {"X-Forwarded-For": "192.0.2.66"}
    plain = build_app(store, make_settings())
    c = _client(plain, "127.0.0.1")
    assert c.post("/api/v1/auth/token", data={"username": "x", "password": "wrong-pw-1"},
                  headers=fwd).status_code == 401
    assert actions(store, "login-failed")[0]["detail"]["ip"] == "127.0.0.1"
    proxied = build_app(store, make_settings(forwarded_allow_ips="127.0.0.1"))
    c = _client(proxied, "127.0.0.1")
    c.post("/api/v1/auth/token", data={"username": "x", "password": "wrong-pw-1"}, headers=fwd)
    assert actions(store, "login-failed")[0]["detail"]["ip"] == "192.0.2.66"


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(120)
@pytest.mark.integration
def test_talus_serve_ignores_forwarded_for_from_loopback(tmp_path):
    """The real command: uvicorn believed X-Forwarded-For from 127.0.0.1 by default."""
    port = _free_port()
    env = {**os.environ, "TALUS_SECRET_KEY": "k" * 48, "TALUS_ADMIN_PASSWORD": PASSWORD,
           "TALUS_TEST_DATABASE_URL": ""}
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--data-dir",
                             str(tmp_path), "--port", str(port)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                httpx.get(base + "/api/v1/health", timeout=2)
                break
            except httpx.HTTPError:
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.3)
        for _ in range(5):                               # the default threshold
            httpx.post(base + "/api/v1/auth/token", headers={"X-Forwarded-For": "192.0.2.66"},
                       data={"username": "admin", "password": "wrong-pw-1"})
        tok = httpx.post(base + "/api/v1/auth/token", headers={"X-Forwarded-For": "192.0.2.67"},
                         data={"username": "admin", "password": PASSWORD})
        # the forged address did not reset the pair backoff: still slowed from 127.0.0.1
        assert tok.status_code == 429
        time.sleep(int(tok.headers["retry-after"]) + 0.2)
        tok = httpx.post(base + "/api/v1/auth/token",
                         data={"username": "admin", "password": PASSWORD})
        assert tok.status_code == 200
        log = httpx.get(base + "/api/v1/audit", headers={
            "Authorization": f"Bearer {tok.json()['access_token']}"}).json()
        ips = {e["detail"].get("ip") for e in log if e["action"].startswith("login")}
        assert ips == {"127.0.0.1"}
    finally:
        proc.terminate()
        proc.wait(timeout=30)
