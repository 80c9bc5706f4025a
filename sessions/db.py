"""Engines and migrations: SQLite (embedded default, WAL) or PostgreSQL, one code path.

SQLite runs in WAL mode with ``synchronous=FULL`` (a committed chunk survives a
process kill and a power cut), foreign keys on and a busy timeout; write
transactions start with ``BEGIN IMMEDIATE`` so two writers queue on the lock
instead of failing when one upgrades a read. PostgreSQL takes an advisory lock
while it migrates, so two processes opening a fresh store do not race.
"""

from __future__ import annotations

import os
from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory

from sessions.errors import StoreError

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
DB_FILENAME = "talus.sqlite3"
_MIGRATION_LOCK = 0x7A1A5  # pg advisory lock key


def database_url(data_dir: str | os.PathLike | None = None,
                 database_url: str | None = None) -> str:
    """The URL to open: explicit URL, explicit data dir, TALUS_DATABASE_URL, TALUS_DATA_DIR."""
    if database_url:
        return database_url
    if data_dir is None:
        env_url = os.environ.get("TALUS_DATABASE_URL")
        if env_url:
            return env_url
        data_dir = os.environ.get("TALUS_DATA_DIR")
    if not data_dir:
        raise StoreError("no store given: pass --data-dir DIR (or set TALUS_DATA_DIR), "
                         "or a database URL (TALUS_DATABASE_URL)")
    path = Path(data_dir).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{(path / DB_FILENAME).resolve()}"


def make_engine(url: str) -> sa.Engine:
    if url.startswith("sqlite"):
        engine = sa.create_engine(url, connect_args={"timeout": 30, "check_same_thread": False})

        @sa.event.listens_for(engine, "connect")
        def _on_connect(dbapi_conn, _record):
            dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (below)
            cur = dbapi_conn.cursor()
            if ":memory:" not in url and url != "sqlite://":
                cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=FULL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        @sa.event.listens_for(engine, "begin")
        def _on_begin(conn):
            conn.exec_driver_sql(conn.get_execution_options().get("sqlite_begin", "BEGIN"))

        return engine
    try:
        return sa.create_engine(url, pool_pre_ping=True)
    except (sa.exc.ArgumentError, ModuleNotFoundError, sa.exc.NoSuchModuleError) as exc:
        raise StoreError(f"cannot use database URL: {exc}") from None


def writer(engine: sa.Engine) -> sa.Engine:
    """The same engine, whose transactions take the write lock at once on SQLite."""
    return engine.execution_options(sqlite_begin="BEGIN IMMEDIATE")


def alembic_config() -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    return cfg


def include_name(name: str | None, type_: str, parent_names) -> bool:
    """Alembic's ``include_name``: everything but the chunk partitions, which the models do
    not list (sessions.partitions makes them)."""
    from sessions import partitions
    return not (type_ == "table" and partitions.is_partition(name))


def head_revision() -> str:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(engine: sa.Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def migrate(engine: sa.Engine, revision: str = "head") -> None:
    """Upgrade the schema to ``revision`` (an older store opens in a newer version)."""
    cfg = alembic_config()
    with writer(engine).begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": _MIGRATION_LOCK})
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)
        from sessions import partitions
        partitions.ensure_months(conn)     # this month's and the next chunk partitions
