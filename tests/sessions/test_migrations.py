"""Versioned schema: the first revision's store opens (upgraded) in this version."""

from __future__ import annotations

import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from sessions import db
from sessions.models import Base
from sessions.store import open_store


def test_store_made_at_first_revision_upgrades_and_keeps_its_data(db_url):
    engine = db.make_engine(db_url)
    db.migrate(engine, "0001")
    assert db.current_revision(engine) == "0001"
    with engine.begin() as conn:
        tables = set(sa.inspect(conn).get_table_names())
        assert "subjects" in tables and "audit_log" not in tables
        conn.execute(sa.text(
            "INSERT INTO subjects (code, body_mass_kg, foot_length_m, affected_side, notes, "
            "created_at, updated_at) VALUES ('OLD1', 70, 0.25, 'left', '', :t, :t)"),
            {"t": "2025-01-01 10:00:00"})
        conn.execute(sa.text("INSERT INTO robots (id, name, created_at) VALUES ('r1', '', :t)"),
                     {"t": "2025-01-01 10:00:00"})
    engine.dispose()

    store = open_store(database_url=db_url)
    try:
        assert db.current_revision(store.engine) == db.head_revision()
        subjects = store.list_subjects()
        assert [s["code"] for s in subjects] == ["OLD1"]
        assert subjects[0]["created_at"].year == 2025
        # the tables of the later revision work
        store.audit(None, "read", f"subject:{subjects[0]['id']}")
        assert store.audit_entries()[0]["target"] == f"subject:{subjects[0]['id']}"
        sess = store.start_session(subjects[0]["id"], "r1", "kalman", {})
        assert sess["status"] == "live"
    finally:
        store.close()


def test_models_match_the_migrated_schema(store):
    with store.engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(  # chunk partitions aside
            conn, opts={"include_name": db.include_name}), Base.metadata)
    assert diff == []


def test_opening_twice_is_idempotent(db_url):
    open_store(database_url=db_url).close()
    store = open_store(database_url=db_url)
    assert db.current_revision(store.engine) == db.head_revision()
    store.close()
