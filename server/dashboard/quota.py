"""Caps on what a logged-in user can make the process hold.

:class:`Quota` counts open leases per user and in total; :meth:`Quota.lease` gives a
:class:`Lease` (a context manager) or raises :class:`QuotaExceeded`. The live WebSocket
takes one lease per connection (``TALUS_LIVE_STREAMS_PER_USER``/``_TOTAL``); the 3D view
one per user and scene (``TALUS_VIEWERS_PER_USER``/``_TOTAL``, :mod:`.viewer`).

:func:`may_see` is the check that a robot or a session exists and that the user's role
may see it, before anything is allocated for it.
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import Any

from server.auth.security import POLICY


class QuotaExceeded(RuntimeError):
    """Too many open streams or views (for this user, or in total)."""


class Lease:
    def __init__(self, quota: Quota, user: Any):
        self._quota = quota
        self._user = user
        self._open = True

    def release(self) -> None:
        if self._open:
            self._open = False
            self._quota._release(self._user)

    def __enter__(self) -> Lease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


class Quota:
    def __init__(self, per_user: int, total: int, what: str):
        self.per_user = per_user
        self.total = total
        self.what = what
        self._by_user: Counter = Counter()
        self._lock = threading.Lock()

    def lease(self, user: Any) -> Lease:
        with self._lock:
            if sum(self._by_user.values()) >= self.total:
                raise QuotaExceeded(f"too many {self.what} open on this server "
                                    f"({self.total}): close one")
            if self._by_user[user] >= self.per_user:
                raise QuotaExceeded(f"you have {self.per_user} {self.what} open: close one")
            self._by_user[user] += 1
            return Lease(self, user)

    def _release(self, user: Any) -> None:
        with self._lock:
            self._by_user[user] -= 1
            if self._by_user[user] <= 0:
                del self._by_user[user]

    def open_count(self, user: Any = None) -> int:
        with self._lock:
            return sum(self._by_user.values()) if user is None else self._by_user[user]


def quota(app, name: str, per_user: int, total: int) -> Quota:
    """The app's quota ``name`` (made on first use)."""
    attr = f"talus_quota_{name}"
    q = getattr(app.state, attr, None)
    if q is None:
        q = Quota(per_user, total, name)
        setattr(app.state, attr, q)
    return q


def may_see(app, user: dict, kind: str, ident: str) -> bool:
    """Whether robot ``ident`` (``kind`` "live") or session ``ident`` ("review") exists
    and the user's role may see it (``robots:read`` / ``patient:read``)."""
    role = user.get("role")
    store = getattr(app.state, "store", None)
    if kind == "live":
        if role not in POLICY["robots:read"]:
            return False
        from server.dashboard.hub import live_hub
        if live_hub(app).known(ident):
            return True
        return store is not None and any(r["id"] == ident for r in store.list_robots())
    if kind == "review":
        if (role not in POLICY["patient:read"] or store is None or not ident.isdigit()
                or not 1 <= int(ident) <= 2**31 - 1):
            return False
        from sessions.errors import NotFound
        try:
            store.session_info(int(ident))
        except (NotFound, ValueError, OverflowError):
            return False
        return True
    return False
