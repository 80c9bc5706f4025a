"""Store fixtures: a fresh store per test on SQLite, or on PostgreSQL when
TALUS_TEST_DATABASE_URL is set (a schema of its own, dropped afterwards)."""

from __future__ import annotations

import pytest

from tests.support.store import temporary_database_url, temporary_store


@pytest.fixture
def store():
    with temporary_store() as s:
        yield s


@pytest.fixture
def db_url():
    with temporary_database_url() as url:
        yield url
