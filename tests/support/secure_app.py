"""One app with the dashboard over a throw-away store (SQLite, or PostgreSQL with
TALUS_TEST_DATABASE_URL), a user per role, a live hub fed by hand: the fixtures of the
tests that attack the service (auth, HTTP limits, uploads, live feeds, the Zenoh plane).

Unlike the API suite's app (one per session, shared), every test gets a fresh app and store,
because these tests change settings, lock accounts, revoke tokens and fill limits. A folder
whose tests all use them star-imports this module in its ``conftest.py``; a test module in
a folder with fixtures of its own star-imports it itself (a module's fixtures win over its
folder's). The fixture functions carry a ``_fixture`` suffix and register under the plain
name, so a test's ``client`` parameter does not shadow an imported ``client``."""

from __future__ import annotations

import itertools
import secrets

import pytest
from fastapi.testclient import TestClient

from server.auth import security
from server.dashboard.cookie_auth import COOKIE
from server.dashboard.live_feed import LiveHub
from tests.support.passwords import hashed
from tests.support.store import EXAMPLE_PROFILE, EXAMPLE_SUBJECT, temporary_store

#: What ``from tests.support.secure_app import *`` brings: the fixtures, under the names
#: tests ask for (``app``, ``client``, ...); helpers are imported by name.
__all__ = ["app_fixture", "as_cookie_fixture", "auth_fixture", "client_fixture",
           "session_fixture", "settings_fixture", "store_fixture", "users_fixture"]

PASSWORD = "correct horse battery"
ROLES = ("admin", "therapist", "clinician")
_codes = itertools.count(1)


def make_settings(**overrides):
    from server.settings import load_settings
    base = dict(secret_key=secrets.token_urlsafe(48), login_user_threshold=3,
                login_ip_threshold=20, max_body_bytes=64 * 1024,
                max_upload_bytes=8 * 1024 * 1024, live_streams_per_user=2,
                live_streams_total=3, viewers_per_user=2, viewers_total=3)
    return load_settings(**{**base, **overrides})


@pytest.fixture(name="store")
def store_fixture():
    with temporary_store(recover=False) as s:
        yield s


@pytest.fixture(name="users")
def users_fixture(store):
    return {role: store.create_user(f"{role}-1", hashed(PASSWORD), role)
            for role in ROLES}


def build_app(store, settings):
    from server.app import create_app
    app = create_app(settings, store=store)
    app.state.talus_live_hub = LiveHub(None)
    return app


@pytest.fixture(name="settings")
def settings_fixture():
    return make_settings()


@pytest.fixture(name="app")
def app_fixture(store, users, settings):
    app = build_app(store, settings)
    yield app
    viewers = getattr(app.state, "talus_viewer_hub", None)
    if viewers is not None:
        viewers.stop()


@pytest.fixture(name="client")
def client_fixture(app):
    with TestClient(app, base_url="http://testserver") as c:
        yield c


def token(settings, user: dict) -> str:
    return security.create_token(settings, user["id"], user["role"],
                                 version=user.get("token_version", 0))


@pytest.fixture(name="auth")
def auth_fixture(settings, users):
    """``auth["therapist"]`` -> headers with that role's bearer token."""
    return {r: {"Authorization": f"Bearer {token(settings, u)}"} for r, u in users.items()}


@pytest.fixture(name="as_cookie")
def as_cookie_fixture(client, settings, users):
    """``as_cookie("clinician")``: the client now carries that role's session cookie."""
    def use(role: str) -> str:
        t = token(settings, users[role])
        client.cookies.set(COOKIE, t)
        return t
    return use


def new_code(prefix: str = "SEC") -> str:
    return f"{prefix}{next(_codes):05d}"


@pytest.fixture(name="session")
def session_fixture(store):
    subject = store.create_subject({**EXAMPLE_SUBJECT, "code": new_code()})
    store.add_profile(subject["id"], "robot-sec", EXAMPLE_PROFILE)
    return store.start_session(subject["id"], "robot-sec", "kalman", {})


def actions(store, action: str | None = None) -> list[dict]:
    rows = store.audit_entries(1000)
    return [r for r in rows if action is None or r["action"] == action]
