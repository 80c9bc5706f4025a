"""Monthly partitions of the sample chunks on PostgreSQL (declarative range partitioning).

On PostgreSQL ``chunks`` is a table partitioned ``BY RANGE (created_at)`` (the time the
chunk was written, UTC), one partition per calendar month, ``chunks_YYYY_MM``, plus
``chunks_default`` for rows outside every month made so far. Reads by session go through
the parent (``ix_chunks_session_t0`` exists on every partition); a month of data is dropped
or archived as one table (``ALTER TABLE chunks DETACH PARTITION chunks_2026_01``), without
a long ``DELETE`` or bloat. The primary key is ``(id, created_at)``: PostgreSQL wants the
partition key in every unique constraint; ``id`` alone is still unique (one sequence).

:func:`ensure_months` makes the partitions of this month and the next ``ahead`` months
(the store calls it when it opens, and each recorder when it starts, see
:func:`ensure_current`). A month that arrives with rows already in ``chunks_default``
(a process that ran for months without reopening) is made by moving those rows into the
new table before attaching it. SQLite has no partitioning: everything here is a no-op.
"""

from __future__ import annotations

import re
import threading
from datetime import UTC, datetime

import sqlalchemy as sa

#: Months made ahead of the current one.
AHEAD_MONTHS = 2
DEFAULT = "chunks_default"
_NAME = re.compile(r"^chunks_(\d{4})_(\d{2})$")
_made: set[tuple[str, str]] = set()   # (engine url, "YYYY_MM") made by this process
_lock = threading.Lock()
_LOCK_KEY = 0x7A1C5_0C4   # pg_advisory_xact_lock: one process makes partitions at a time


def month_start(year: int, month: int) -> datetime:
    """``year-month-01 00:00 UTC``, ``month`` may run past 12 (it carries into the year)."""
    year, month = year + (month - 1) // 12, (month - 1) % 12 + 1
    return datetime(year, month, 1, tzinfo=UTC)


def partition_name(start: datetime) -> str:
    return f"chunks_{start.year:04d}_{start.month:02d}"


def is_partition(name: str | None) -> bool:
    """Whether ``name`` is one of the chunk partitions (not in the models' metadata)."""
    return bool(name) and (name == DEFAULT or _NAME.match(name) is not None)


def is_partitioned(conn: sa.Connection) -> bool:
    if conn.dialect.name != "postgresql":
        return False
    return bool(conn.execute(sa.text(
        "SELECT 1 FROM pg_partitioned_table p JOIN pg_class c ON c.oid = p.partrelid "
        "WHERE c.relname = 'chunks' AND c.relnamespace = "
        "(SELECT oid FROM pg_namespace WHERE nspname = current_schema())")).first())


def existing(conn: sa.Connection) -> set[str]:
    """Names of the partitions of ``chunks`` in the current schema."""
    rows = conn.execute(sa.text(
        "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid "
        "JOIN pg_class p ON p.oid = i.inhparent WHERE p.relname = 'chunks' "
        "AND p.relnamespace = (SELECT oid FROM pg_namespace WHERE nspname = current_schema())"))
    return {r[0] for r in rows}


def ensure_months(conn: sa.Connection, now: datetime | None = None, ahead: int = AHEAD_MONTHS,
                  since: datetime | None = None) -> list[str]:
    """Make the month partitions from ``since`` (default: this month) to ``ahead`` months
    after ``now``, and the default partition; returns the names made. No-op off PostgreSQL
    or on an unpartitioned table."""
    if not is_partitioned(conn):
        return []
    conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": _LOCK_KEY})
    now = (now or datetime.now(UTC)).astimezone(UTC)
    first = (since or now).astimezone(UTC)
    have = existing(conn)
    made = []
    if DEFAULT not in have:
        conn.execute(sa.text(f"CREATE TABLE {DEFAULT} PARTITION OF chunks DEFAULT"))
        made.append(DEFAULT)
    k = 0
    while True:
        lo = month_start(first.year, first.month + k)
        if lo > month_start(now.year, now.month + ahead):
            break
        hi = month_start(lo.year, lo.month + 1)
        name = partition_name(lo)
        if name not in have:
            _make_month(conn, name, lo, hi)
            made.append(name)
        k += 1
    return made


def _make_month(conn: sa.Connection, name: str, lo: datetime, hi: datetime) -> None:
    bounds = {"lo": lo, "hi": hi}
    moved = conn.execute(sa.text(
        f"SELECT 1 FROM {DEFAULT} WHERE created_at >= :lo AND created_at < :hi LIMIT 1"),
        bounds).first()
    if not moved:
        conn.execute(sa.text(
            f"CREATE TABLE {name} PARTITION OF chunks FOR VALUES FROM "
            f"('{lo.isoformat()}') TO ('{hi.isoformat()}')"))
        return
    # Rows of that month already sit in the default partition: move them, then attach.
    conn.execute(sa.text(f"CREATE TABLE {name} (LIKE chunks INCLUDING DEFAULTS "
                         f"INCLUDING CONSTRAINTS)"))
    conn.execute(sa.text(f"INSERT INTO {name} SELECT * FROM {DEFAULT} "
                         f"WHERE created_at >= :lo AND created_at < :hi"), bounds)
    conn.execute(sa.text(f"DELETE FROM {DEFAULT} WHERE created_at >= :lo AND created_at < :hi"),
                 bounds)
    conn.execute(sa.text(f"ALTER TABLE chunks ATTACH PARTITION {name} FOR VALUES FROM "
                         f"('{lo.isoformat()}') TO ('{hi.isoformat()}')"))


def ensure_current(engine: sa.Engine, now: datetime | None = None) -> None:
    """:func:`ensure_months` once per month per engine in this process (cheap to call)."""
    if engine.dialect.name != "postgresql":
        return
    now = (now or datetime.now(UTC)).astimezone(UTC)
    key = (str(engine.url), f"{now.year:04d}_{now.month:02d}")
    with _lock:
        if key in _made:
            return
    with engine.begin() as conn:
        ensure_months(conn, now)
    with _lock:
        _made.add(key)
