"""Token revocation: a version number per user that every token carries.

A token issued under version ``v`` (claim ``ver``) is valid while the user's
``token_version`` is still ``v``. :meth:`TokensMixin.revoke_tokens` (logout, a password
change) and disabling the account (:meth:`sessions.store.users.UsersMixin.set_user_disabled`)
increase it, so every token issued before stops working at once, on every API process (the
version is in the shared store), and enabling the account again does not revive them.
"""

from __future__ import annotations

from typing import Any

from sessions import audit
from sessions.models import User
from sessions.store.base import StoreBase, row


class TokensMixin(StoreBase):
    """The per-user token version."""

    def token_version(self, user_id: int) -> int:
        with self.read() as s:
            return int(row(s, User, user_id, "user").token_version or 0)

    def revoke_tokens(self, user_id: int, by: Any = None, reason: str = "logout") -> int:
        """Invalidate every token of the user issued so far; the new version."""
        with self.write() as s:
            u = row(s, User, user_id, "user", lock=True)
            u.token_version = (u.token_version or 0) + 1
            audit.record(s, by, reason, f"user:{user_id}", {"token_version": u.token_version})
            return int(u.token_version)

    def change_password(self, user_id: int, password_hash: str, by: Any = None) -> int:
        """Set a new password hash and revoke the user's tokens; the new token version."""
        with self.write() as s:
            u = row(s, User, user_id, "user", lock=True)
            u.password_hash = password_hash
            u.token_version = (u.token_version or 0) + 1
            audit.record(s, by, "password", f"user:{user_id}",
                         {"token_version": u.token_version})
            return int(u.token_version)
