"""The SQLite store file is mode 0600 and a store folder Talus creates 0700 (password
hashes, subjects and the audit log unreadable by other local users); the last-admin rule
holds when two admins demote (or disable) each other at once, on two real connections."""

from __future__ import annotations

import os
import stat
import threading

import pytest

from server.auth import security
from sessions.errors import Conflict
from tests.support.secure_app import *  # noqa: F403  (fixtures: a fresh app per test)
from tests.support.store import env_database_url

HASH = security.hash_password("correct horse battery")


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture()
def loose_umask():
    old = os.umask(0o022)           # the usual umask: files 0644, folders 0755
    yield
    os.umask(old)


def test_a_new_store_and_its_folder_are_private(tmp_path, loose_umask):
    from sessions.store import open_store
    data = tmp_path / "new" / "data"
    store = open_store(data_dir=data, recover=False)
    try:
        store.create_user("admin", HASH, "admin")          # the WAL and shm files exist
        assert _mode(data) == 0o700
        files = [p for p in data.iterdir() if p.name.startswith("talus.sqlite3")]
        assert {p.name for p in files} >= {"talus.sqlite3"}
        assert {p.name: _mode(p) for p in files} == {p.name: 0o600 for p in files}
    finally:
        store.close()


def test_an_existing_store_file_is_tightened(tmp_path, loose_umask):
    from sessions.store import open_store
    store = open_store(data_dir=tmp_path, recover=False)
    store.close()
    db = tmp_path / "talus.sqlite3"
    db.chmod(0o644)
    open_store(data_dir=tmp_path, recover=False).close()
    assert _mode(db) == 0o600


def test_the_folder_the_secret_key_creates_is_private(tmp_path, loose_umask):
    from server.settings import init_secret
    data = tmp_path / "fresh"
    key = init_secret(data)
    assert _mode(data) == 0o700 and _mode(key) == 0o600


def _at_once(calls) -> list:
    """Run ``calls`` on threads (a connection each) released together; their results."""
    barrier = threading.Barrier(len(calls))
    out: list = [None] * len(calls)

    def run(i, call):
        barrier.wait()
        try:
            out[i] = call()
        except Conflict as exc:
            out[i] = exc
    threads = [threading.Thread(target=run, args=(i, c)) for i, c in enumerate(calls)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    return out


def _enabled_admins(store) -> list[str]:
    return [u["username"] for u in store.list_users()
            if u["role"] == "admin" and not u["disabled"]]


@pytest.mark.parametrize("how", ["demote", "disable"])
def test_two_admins_removing_each_other_leave_one(store, how):
    """Each try races the two enabled admins; the survivor meets a new admin next try."""
    survivor = store.create_user("boss-0", HASH, "admin")
    for n in range(1, 9):
        pair = (survivor, store.create_user(f"boss-{n}", HASH, "admin"))
        if how == "demote":
            calls = [lambda u=u: store.set_user_role(u["id"], "clinician") for u in pair]
        else:
            calls = [lambda u=u: store.set_user_disabled(u["id"], True) for u in pair]
        out = _at_once(calls)
        left = _enabled_admins(store)
        assert len(left) == 1, (n, left, out)           # never none
        assert sum(isinstance(o, Conflict) for o in out) == 1
        survivor = next(u for u in pair if u["username"] == left[0])
    assert store.backend == ("postgresql" if env_database_url() else "sqlite")
