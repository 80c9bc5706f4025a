"""Users, the login backoff and the audit log (the accounts side of :class:`Store`).

Passwords arrive hashed (server.auth.security hashes them); the backoff and the audit
entries themselves live in :mod:`sessions.audit`, these methods give them a transaction.
"""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa

from sessions import audit
from sessions.errors import Conflict, StoreInputError
from sessions.models import ROLES, User
from sessions.store.base import NAME, StoreBase, check_match, row


def _user(u: User) -> dict[str, Any]:
    return {"id": u.id, "username": u.username, "role": u.role, "disabled": u.disabled,
            "created_at": u.created_at, "token_version": u.token_version or 0}


class UsersMixin(StoreBase):
    """Accounts, login backoff and the audit log."""

    # -- audit ----------------------------------------------------------------------------

    def audit(self, user: Any | None, action: str, target: str,
              detail: dict[str, Any] | None = None) -> None:
        with self.write() as s:
            audit.record(s, user, action, target, detail)

    def audit_entries(self, limit: int = 100, offset: int = 0, **filters: Any
                      ) -> list[dict[str, Any]]:
        """Newest first; ``filters``: ``username``, ``action``, ``subject_id``, ``since``,
        ``until`` (see :func:`sessions.audit.entries`)."""
        with self.read() as s:
            return audit.entries(s, limit, offset, **filters)

    def audit_count(self, **filters: Any) -> int:
        """Rows :meth:`audit_entries` pages through with the same ``filters``."""
        with self.read() as s:
            return audit.count(s, **filters)

    # -- users ----------------------------------------------------------------------------

    def create_user(self, username: str, password_hash: str, role: str) -> dict[str, Any]:
        check_match(NAME, username, "username")
        if role not in ROLES:
            raise StoreInputError(f"role must be one of {ROLES}, got {role!r}", field="role")
        with self.write() as s:
            if s.scalar(sa.select(User.id).where(User.username == username)) is not None:
                raise Conflict(f"user {username!r} already exists")
            u = User(username=username, password_hash=password_hash, role=role, disabled=False)
            s.add(u)
            s.flush()
            return _user(u)

    def user_count(self) -> int:
        with self.read() as s:
            return int(s.scalar(sa.select(sa.func.count(User.id))))

    def get_user(self, user_id: int) -> dict[str, Any]:
        with self.read() as s:
            u = row(s, User, user_id, "user")
            return _user(u)

    def user_credentials(self, username: str) -> tuple[dict[str, Any], str] | None:
        """The user and its password hash, or None (for the login route only)."""
        with self.read() as s:
            u = s.scalar(sa.select(User).where(User.username == username))
            return None if u is None else (_user(u), u.password_hash)

    def set_password_hash(self, user_id: int, password_hash: str) -> None:
        with self.write() as s:
            u = row(s, User, user_id, "user")
            u.password_hash = password_hash

    def list_users(self) -> list[dict[str, Any]]:
        with self.read() as s:
            return [_user(u) for u in s.scalars(sa.select(User).order_by(User.id))]

    def set_user_role(self, user_id: int, role: str, by: Any = None) -> dict[str, Any]:
        """Change an account's role; the last enabled admin keeps theirs (409)."""
        if role not in ROLES:
            raise StoreInputError(f"role must be one of {ROLES}, got {role!r}", field="role")
        with self.write() as s:
            if role != "admin":
                self._lock_admins(s)
            u = row(s, User, user_id, "user", lock=True)
            if u.role == "admin" and role != "admin":
                self._keep_an_admin(s, user_id)
            was, u.role = u.role, role
            audit.record(s, by, "role", f"user:{user_id}", {"role": role, "was": was})
            return _user(u)

    @staticmethod
    def _lock_admins(s) -> None:
        """Lock the enabled admins' rows (in id order, so two such transactions queue
        instead of deadlocking) before an admin may lose the role or be disabled. Without
        it, on PostgreSQL, two admins demoting each other at once each counted the other
        as the remaining admin, and both commits left none; with it the second waits, sees
        the first's commit, and is refused. (SQLite's writers are serialised already.)"""
        s.execute(sa.select(User.id).where(User.role == "admin", User.disabled.is_(False))
                  .order_by(User.id).with_for_update())

    @staticmethod
    def _keep_an_admin(s, user_id: int) -> None:
        others = s.scalar(sa.select(sa.func.count(User.id)).where(
            User.role == "admin", User.disabled.is_(False), User.id != user_id))
        if not others:
            raise Conflict("the last enabled admin cannot lose the admin role or be disabled")

    def set_user_disabled(self, user_id: int, disabled: bool, by: Any = None) -> dict[str, Any]:
        with self.write() as s:
            if disabled:
                self._lock_admins(s)
            u = row(s, User, user_id, "user", lock=True)
            if disabled and u.role == "admin" and not u.disabled:
                self._keep_an_admin(s, user_id)
            u.disabled = disabled
            if disabled:  # its tokens stay dead when it is enabled again
                u.token_version = (u.token_version or 0) + 1
            audit.record(s, by, "disable" if disabled else "enable", f"user:{user_id}")
            return _user(u)

    # -- login backoff --------------------------------------------------------------------

    def login_locked_for_s(self, keys: list[str]) -> float:
        with self.read() as s:
            return audit.locked_for_s(s, keys)

    def login_failed(self, keys: list[tuple[str, audit.BackoffPolicy]]) -> None:
        with self.write() as s:
            audit.failed(s, keys)

    def login_state(self, keys: list[str]) -> dict[str, dict]:
        with self.read() as s:
            return audit.state(s, keys)

    def login_succeeded(self, keys: list[str], known: str | None = None) -> None:
        with self.write() as s:
            audit.succeeded(s, keys, known)
