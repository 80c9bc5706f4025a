"""Sample chunks in monthly partitions on PostgreSQL (sessions.partitions, migration 0004);
the same migration on SQLite only adds the column. On PostgreSQL these run against the
server of ``TALUS_TEST_DATABASE_URL`` (scripts/check: 127.0.0.1:5432, database test), each
in a throw-away schema (tests/support/store.py)."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from sessions import db, partitions
from sessions.models import Base
from sessions.store import open_store
from tests.support.store import EXAMPLE_SUBJECT, env_database_url

pg_only = pytest.mark.skipif(not (env_database_url() or "").startswith("postgresql"),
                             reason="PostgreSQL only (TALUS_TEST_DATABASE_URL)")


def _record(store, robot: str, n: int = 5000, start: int = 0):
    subject = store.create_subject({**EXAMPLE_SUBJECT, "code": f"P-{robot}"})
    sess = store.start_session(subject["id"], robot, "kalman", {})
    rec = store.recorder(sess["id"])
    seq = np.arange(start, start + n, dtype=np.int64)
    samples = {"t_s": seq * 0.0005, "theta_rad": np.sin(seq * 1e-3),
               "theta_dot_rad_s": np.cos(seq * 1e-3), "tau_robot_nm": np.zeros(n)}
    rec.append(seq, samples, {"tau_ankle_nm": np.ones(n)})
    rec.close()
    return sess


def test_month_arithmetic():
    assert partitions.month_start(2026, 13) == datetime(2027, 1, 1, tzinfo=UTC)
    assert partitions.month_start(2026, 12) == datetime(2026, 12, 1, tzinfo=UTC)
    assert partitions.partition_name(datetime(2027, 3, 1, tzinfo=UTC)) == "chunks_2027_03"
    assert partitions.is_partition("chunks_2027_03") and partitions.is_partition("chunks_default")
    assert not partitions.is_partition("chunks") and not partitions.is_partition("sessions")


def test_chunks_have_created_at_and_read_back(store):
    sess = _record(store, "pa")
    data = store.read_samples(sess["id"])
    np.testing.assert_array_equal(data["seq"], np.arange(5000))
    with store.engine.connect() as conn:
        rows = conn.execute(sa.text("SELECT created_at FROM chunks")).all()
    assert rows and all(r[0] is not None for r in rows)


@pg_only
def test_postgres_chunks_are_partitioned_by_month(store):
    with store.engine.connect() as conn:
        assert partitions.is_partitioned(conn)
        names = partitions.existing(conn)
    now = datetime.now(UTC)
    want = {partitions.partition_name(partitions.month_start(now.year, now.month + k))
            for k in range(partitions.AHEAD_MONTHS + 1)}
    assert want | {partitions.DEFAULT} <= names
    sess = _record(store, "pb")
    with store.engine.connect() as conn:
        where = dict(conn.execute(sa.text(
            "SELECT tableoid::regclass::text, count(*) FROM chunks GROUP BY 1")).all())
        plan = "\n".join(r[0] for r in conn.execute(sa.text(
            "EXPLAIN SELECT * FROM chunks WHERE created_at >= :lo AND created_at < :hi"),
            {"lo": partitions.month_start(now.year, now.month),
             "hi": partitions.month_start(now.year, now.month + 1)}))
    this_month = partitions.partition_name(partitions.month_start(now.year, now.month))
    assert set(where) == {this_month}               # every chunk in this month's table
    assert this_month in plan and "chunks_default" not in plan   # the planner prunes
    assert store.read_samples(sess["id"])["seq"].size == 5000


@pg_only
def test_a_month_made_late_takes_its_rows_out_of_the_default_partition(store):
    sess = _record(store, "pc")
    far = datetime(2031, 5, 17, tzinfo=UTC)     # no partition for it yet: default
    with store.engine.begin() as conn:
        conn.execute(sa.text("UPDATE chunks SET created_at = :t WHERE session_id = :s"),
                     {"t": far, "s": sess["id"]})
        assert conn.execute(sa.text("SELECT count(*) FROM chunks_default")).scalar() > 0
        made = partitions.ensure_months(conn, now=far, ahead=0)
    assert made == ["chunks_2031_05"]
    with store.engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM chunks_default")).scalar() == 0
        assert conn.execute(sa.text("SELECT count(*) FROM chunks_2031_05")).scalar() > 0
    assert store.read_samples(sess["id"])["seq"].size == 5000


def test_migration_keeps_chunks_written_before_it(db_url):
    engine = db.make_engine(db_url)
    db.migrate(engine, "0003")
    engine.dispose()
    store = open_store(database_url=db_url)       # at head: record, then go back to 0003
    sess = _record(store, "pd")
    store.close()
    engine = db.make_engine(db_url)
    _downgrade(engine)
    with engine.connect() as conn:
        cols = {c["name"] for c in sa.inspect(conn).get_columns("chunks")}
        assert "created_at" not in cols
        assert conn.execute(sa.text("SELECT count(*) FROM chunks")).scalar() > 0
    engine.dispose()
    store = open_store(database_url=db_url)       # upgrades again: 0003 -> 0004
    try:
        assert db.current_revision(store.engine) == db.head_revision()
        np.testing.assert_array_equal(store.read_samples(sess["id"])["seq"], np.arange(5000))
        with store.engine.connect() as conn:
            started = conn.execute(sa.text("SELECT started_at FROM sessions WHERE id = :i"),
                                   {"i": sess["id"]}).scalar()
            created = {r[0] for r in conn.execute(sa.text("SELECT created_at FROM chunks"))}
            assert created == {started}              # old chunks take the session's start
            diff = compare_metadata(MigrationContext.configure(
                conn, opts={"include_name": db.include_name}), Base.metadata)
        assert diff == []
    finally:
        store.close()


def _downgrade(engine) -> None:
    from alembic import command
    cfg = db.alembic_config()
    with db.writer(engine).begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, "0003")
