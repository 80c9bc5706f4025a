"""The audit log (who read, exported or changed what) and the failed-login backoff.

Both live in the store so that several stateless API processes share them.

Backoff: each failed login counts against keys (:mod:`server.auth.throttle` names them). From the
``threshold``-th failure of a key on, the key is locked for
``base_s * 2**(count - threshold)`` seconds (at most ``max_s``); a login on a
locked key is refused at once, without checking the password, and a success
clears the pair's key, as does an hour without failures. Nobody sleeps: the caller
answers 429 with Retry-After.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from sessions.models import AuditEntry, LoginFailure, utcnow


def record(s: Session, user: Any | None, action: str, target: str,
           detail: dict[str, Any] | None = None) -> None:
    """Add one audit row (inside the caller's transaction). ``user`` has ``id``/``username``."""
    s.add(AuditEntry(user_id=getattr(user, "id", None),
                     username=getattr(user, "username", None) or "-",
                     action=action, target=target[:128], detail=detail or {}))


def entries(s: Session, limit: int = 100, offset: int = 0, *, username: str | None = None,
            action: str | None = None, subject_id: int | None = None,
            since: datetime | None = None, until: datetime | None = None
            ) -> list[dict[str, Any]]:
    """Audit rows, newest first, optionally of one user (name), one action, one subject
    (its ``subject:ID`` row and those of its sessions, ``session:ID``) and a time range
    (``since <= at <= until``)."""
    q = _filtered(s, sa.select(AuditEntry), username, action, subject_id, since, until)
    rows = s.scalars(q.order_by(AuditEntry.id.desc()).limit(limit).offset(offset)).all()
    return [{"id": r.id, "at": r.at, "user_id": r.user_id, "username": r.username,
             "action": r.action, "target": r.target, "detail": r.detail} for r in rows]


def count(s: Session, *, username: str | None = None, action: str | None = None,
          subject_id: int | None = None, since: datetime | None = None,
          until: datetime | None = None) -> int:
    """How many audit rows :func:`entries` pages through with the same filters."""
    q = sa.select(sa.func.count()).select_from(AuditEntry)
    return int(s.scalar(_filtered(s, q, username, action, subject_id, since, until)))


def _filtered(s: Session, q, username, action, subject_id, since, until):
    if username:
        q = q.where(AuditEntry.username == username)
    if action:
        q = q.where(AuditEntry.action == action)
    if since is not None:
        q = q.where(AuditEntry.at >= since)
    if until is not None:
        q = q.where(AuditEntry.at <= until)
    if subject_id is not None:
        from sessions.models import Session as SessionRow
        ids = s.scalars(sa.select(SessionRow.id).where(SessionRow.subject_id == subject_id))
        q = q.where(AuditEntry.target.in_([f"subject:{subject_id}"]
                                          + [f"session:{i}" for i in ids]))
    return q


@dataclass(frozen=True)
class BackoffPolicy:
    threshold: int = 5
    base_s: float = 1.0
    max_s: float = 300.0
    #: A key's count starts again after this long without a failure.
    forget_after_s: float = 3600.0


def locked_for_s(s: Session, keys: list[str]) -> float:
    """Seconds until every key is unlocked (0 when none is locked)."""
    now = utcnow()
    wait = 0.0
    for row in s.scalars(sa.select(LoginFailure).where(LoginFailure.key.in_(keys))):
        if row.locked_until is not None and row.locked_until > now:
            wait = max(wait, (row.locked_until - now).total_seconds())
    return math.ceil(wait) if wait > 0 else 0.0


def failed(s: Session, keys: list[tuple[str, BackoffPolicy]]) -> None:
    now = utcnow()
    for key, policy in keys:
        row = s.get(LoginFailure, key, with_for_update=True)
        if row is None:
            row = LoginFailure(key=key, count=0, last_at=now)
            s.add(row)
        if now - row.last_at > timedelta(seconds=policy.forget_after_s):
            row.count = 0
        row.count += 1
        row.last_at = now
        if row.count >= policy.threshold:
            delay = min(policy.base_s * 2.0 ** (row.count - policy.threshold), policy.max_s)
            row.locked_until = now + timedelta(seconds=delay)


def state(s: Session, keys: list[str]) -> dict[str, dict[str, Any]]:
    """The rows of ``keys`` that exist: ``{key: {count, last_at, locked_until}}``."""
    return {r.key: {"count": r.count, "last_at": r.last_at, "locked_until": r.locked_until}
            for r in s.scalars(sa.select(LoginFailure).where(LoginFailure.key.in_(keys)))}


def succeeded(s: Session, keys: list[str], known: str | None = None) -> None:
    """Clear ``keys``; ``known`` (a row that never locks) records when the success was."""
    s.execute(sa.delete(LoginFailure).where(LoginFailure.key.in_(keys)))
    if known is not None:
        row = s.get(LoginFailure, known, with_for_update=True)
        if row is None:
            s.add(LoginFailure(key=known, count=0, last_at=utcnow()))
        else:
            row.last_at = utcnow()
