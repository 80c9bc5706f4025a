"""Engines and migrations: SQLite (embedded default, WAL) or PostgreSQL, one code path.

SQLite runs in WAL mode with ``synchronous=FULL`` (a committed chunk survives a
process kill and a power cut), foreign keys on and a busy timeout; write
transactions start with ``BEGIN IMMEDIATE`` so two writers queue on the lock
instead of failing when one upgrades a read. PostgreSQL takes an advisory lock
while it migrates, so two processes opening a fresh store do not race.

The SQLite file holds password hashes, subjects and the audit log: it is created mode
0600 (SQLite gives its ``-wal`` and ``-shm`` files the database file's mode) and a
store folder Talus creates is mode 0700, whatever the umask; a store file found readable
by others is made 0600 when opened. A data folder (or store file) this process cannot
write in is refused when it is opened, saying whose it is and how to fix it
(:func:`check_writable`), rather than by SQLite's "unable to open database file".
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory

from sessions.errors import DataDirError, StoreError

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
    """``data_dir``, created mode 0700 if it does not exist (its parents as usual), and
    checked writable by this process (:func:`check_writable`)."""
    path = Path(data_dir).expanduser()
    if not path.exists():
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            parent = next((p for p in path.parents if p.exists()), path.parent)
            raise DataDirError(_not_writable(f"cannot create the data folder {path}: its "
                                             f"parent {parent}", parent, exc)) from None
        path.chmod(DIR_MODE)            # mkdir's mode is masked by the umask; this is not
    check_writable(path)
    return path


def check_writable(path: Path) -> None:
    """Refuse a data folder (or a store file in it) this process cannot write, in words:
    SQLite would only say "unable to open database file". A file is really made and
    removed, since the mode bits do not tell the whole story (read-only mounts, ACLs, user
    namespaces, root without its capabilities)."""
    try:
        fd, probe = tempfile.mkstemp(dir=path, prefix=".talus-write-check-")
    except OSError as exc:
        raise DataDirError(_not_writable(f"the data folder {path}", path, exc)) from None
    os.close(fd)
    os.unlink(probe)
    for name in (DB_FILENAME, f"{DB_FILENAME}-wal", f"{DB_FILENAME}-shm"):
        try:                             # opened for writing, nothing written
            os.close(os.open(path / name, os.O_WRONLY | os.O_APPEND))
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise DataDirError(_not_writable(f"the store file {path / name}", path / name,
                                             exc)) from None


def _who(uid: int, gid: int) -> str:
    import grp
    import pwd
    try:
        user = f"uid {uid} ({pwd.getpwuid(uid).pw_name})"
    except KeyError:
        user = f"uid {uid}"
    try:
        group = f"gid {gid} ({grp.getgrgid(gid).gr_name})"
    except KeyError:
        group = f"gid {gid}"
    return f"{user}, {group}"


def _not_writable(what: str, target: Path, exc: OSError) -> str:
    """``what`` (naming ``target``) cannot be written: who this process is, who owns
    ``target``, and how to fix it."""
    if exc.errno == errno.EROFS:
        return f"{what} is on a read-only file system; mount it writable or choose another " \
               "--data-dir"
    if exc.errno not in (errno.EACCES, errno.EPERM):
        return f"{what} cannot be written: {exc.strerror}"
    uid, gid = os.geteuid(), os.getegid()
    me = f"{what} is not writable by this process ({_who(uid, gid)})"
    try:
        st = target.stat()
    except OSError:
        return f"{me}: {exc.strerror}; choose another --data-dir"
    owner = f"it is owned by {_who(st.st_uid, st.st_gid)}, mode {stat.S_IMODE(st.st_mode):04o}"
    if st.st_uid == uid:
        fix = f"chmod u+rw{'x' if target.is_dir() else ''} {target}"
    else:
        fix = (f"make it this user's: chown {uid}:{gid} {target} (for a container's bind "
               f"mount, the folder on the host; with rootless podman: podman unshare chown "
               f"{uid}:{gid} HOST_DIR), or run as its owner (docker/podman run --user "
               f"{st.st_uid}:{st.st_gid}), or choose another --data-dir")
    return f"{me}: {owner}. Fix: {fix}"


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
