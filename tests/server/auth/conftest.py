"""The service under attack: a fresh app and store per test (tests/support/secure_app.py)."""

from tests.support.secure_app import (  # noqa: F401  (fixtures: a fresh app per test)
    app_fixture,
    as_cookie_fixture,
    auth_fixture,
    client_fixture,
    session_fixture,
    settings_fixture,
    store_fixture,
    users_fixture,
)
