"""API fixtures: one app over a throw-away store (SQLite, or PostgreSQL when
TALUS_TEST_DATABASE_URL is set), a user per role and their tokens."""

from __future__ import annotations

import itertools

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.auth import security
from server.settings import load_settings
from tests.support.passwords import hashed
from tests.support.store import EXAMPLE_PROFILE, EXAMPLE_SUBJECT, temporary_store

PASSWORD = "correct horse battery"
ROLES = ("admin", "therapist", "clinician")
_codes = itertools.count(1)


@pytest.fixture(scope="session")
def settings():
    return load_settings(secret_key="test-secret-" + "x" * 40, token_expire_minutes=5,
                         max_body_bytes=64 * 1024, login_user_threshold=3,
                         login_ip_threshold=10_000)


@pytest.fixture(scope="session")
def store():
    with temporary_store(recover=False) as s:
        yield s


@pytest.fixture(scope="session")
def users(store):
    out = {}
    for role in ROLES:
        out[role] = store.create_user(f"{role}-1", hashed(PASSWORD), role)
    return out


@pytest.fixture(scope="session")
def app(settings, store, users):
    return create_app(settings, store=store, web=False)


@pytest.fixture(scope="session")
def client(app):
    with TestClient(app, raise_server_exceptions=True) as c:
        yield c


@pytest.fixture(scope="module")
def tokens(settings, users):
    """Minted for each test module: a token lives ``token_expire_minutes`` (5), and a worker
    of a parallel run may reach a module later than that after the app was made."""
    return {role: security.create_token(settings, u["id"], role) for role, u in users.items()}


@pytest.fixture(scope="module")
def auth(tokens):
    """``auth["therapist"]`` -> headers with that role's bearer token."""
    return {role: {"Authorization": f"Bearer {t}"} for role, t in tokens.items()}


def _next_code(prefix: str = "T") -> str:
    return f"{prefix}{next(_codes):05d}"


@pytest.fixture(scope="session")
def new_code():
    """``new_code("S")`` -> a code no other test uses (the API store is shared)."""
    return _next_code


@pytest.fixture
def subject(store, new_code):
    return store.create_subject({**EXAMPLE_SUBJECT, "code": new_code("SUBJ")})


@pytest.fixture
def profile(store, subject):
    return store.add_profile(subject["id"], "robot-a", EXAMPLE_PROFILE)
