"""The service under attack: a fresh app and store per test (tests/support/secure_app.py)."""

from tests.support.secure_app import *  # noqa: F403  (fixtures: a fresh app per test)
