"""Engines and migrations: SQLite (embedded default, WAL) or PostgreSQL, one code path.

SQLite runs in WAL mode with ``synchronous=FULL`` (a committed chunk survives a
process kill and a power cut), foreign keys on and a busy timeout; write
transactions start with ``BEGIN IMMEDIATE`` so two writers queue on the lock
instead of failing when one upgrades a read. PostgreSQL takes an advisory lock
while it migrates, so two processes opening a fresh store do not race.

The SQLite file holds password hashes, subjects and the audit log: it is created mode
0600 (SQLite gives its ``-wal`` and ``-shm`` files the database file's mode) and a
store folder Talus creates is mode 0700, whatever the umask; a store file found readable
by others is made 0600 when opened.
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
    path = private_dir(data_dir)
    return f"sqlite:///{(path / DB_FILENAME).resolve()}"


#: the modes of the store's folder (when Talus creates it) and of its files
DIR_MODE, FILE_MODE = 0o700, 0o600


def private_dir(data_dir: str | os.PathLike) -> Path:
    """``data_dir``, created mode 0700 if it does not exist (its parents as usual)."""
    path = Path(data_dir).expanduser()
    if not path.exists():
        path.mkdir(parents=True, exist_ok=True)
        path.chmod(DIR_MODE)            # mkdir's mode is masked by the umask; this is not
    return path


def private_sqlite_file(url: str) -> None:
    """Create the SQLite file of ``url`` mode 0600 (before SQLite creates it with the
    umask's mode), or tighten an existing one (and its -wal/-shm files) to 0600."""
    database = sa.engine.make_url(url).database
    if not database or database == ":memory:" or database.startswith("file:"):
        return
    path = Path(database)
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE))
    except FileExistsError:
        pass
    except OSError:
        return                          # a missing folder: SQLite's own error says so
    for p in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):
        try:
            if p.stat().st_mode & 0o077:
                p.chmod(FILE_MODE)
        except OSError:
            continue


def make_engine(url: str) -> sa.Engine:
    if url.startswith("sqlite"):
        private_sqlite_file(url)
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
