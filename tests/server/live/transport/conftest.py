"""The command path's tests drive the API too: the attacked service's fresh app per test
(tests/support/secure_app.py)."""

from tests.support.secure_app import *  # noqa: F403  (fixtures: a fresh app per test)
