"""Throw-away stores for tests, on SQLite or, with ``TALUS_TEST_DATABASE_URL``, PostgreSQL.

On PostgreSQL each store lives in a fresh schema (``talus_test_<random>``) selected
through the connection's ``search_path`` and dropped afterwards, so test runs of
several engineers on one server do not see each other. The synthetic 2 kHz stream and
the example subject are the storage benchmark's (:mod:`sessions.bench`), re-exported.
"""

from __future__ import annotations

import copy
import os
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import quote

import sqlalchemy as sa

from estimation.profile import MOCKUP_PROFILE_JSON
from sessions.bench import EXAMPLE_SUBJECT, synthetic_stream

__all__ = ["EXAMPLE_PROFILE", "EXAMPLE_SUBJECT", "env_database_url", "synthetic_stream",
           "temporary_database_url", "temporary_store"]

ENV = "TALUS_TEST_DATABASE_URL"

#: The thesis's mock-up profile (a copy of the one home, estimation.profile, in the profile
#: JSON form of docs/design.md: tests may change their copy).
EXAMPLE_PROFILE = copy.deepcopy(MOCKUP_PROFILE_JSON)


def env_database_url() -> str | None:
    return os.environ.get(ENV) or None


@contextmanager
def temporary_database_url() -> Iterator[str]:
    """A URL for an empty store (SQLite file in a temp dir, or a fresh PostgreSQL schema)."""
    base = env_database_url()
    if not base:
        with tempfile.TemporaryDirectory(prefix="talus-store-") as d:
            yield f"sqlite:///{d}/talus.sqlite3"
        return
    schema = f"talus_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
        sep = "&" if "?" in base else "?"
        yield f"{base}{sep}options={quote(f'-csearch_path={schema}')}"
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
        admin.dispose()


@contextmanager
def temporary_store(**kwargs) -> Iterator:
    """An open, migrated, empty :class:`sessions.store.Store`, closed and removed after."""
    from sessions.store import open_store
    with temporary_database_url() as url:
        store = open_store(database_url=url, **kwargs)
        try:
            yield store
        finally:
            store.close()
