"""The store's plumbing and input checks, shared by every concern of :class:`Store`.

:class:`StoreBase` holds the engine and opens the transactions (``read`` on the pooled
engine, ``write`` on the writer of :func:`sessions.db.writer`); the helpers check a
value at the boundary and raise :class:`~sessions.errors.StoreInputError` naming the
field, and :func:`json_safe` makes a value storable as JSON on either backend.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session as OrmSession

from sessions import db
from sessions.errors import NotFound, StoreInputError
from sessions.models import Session

#: A user name or a subject code.
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
#: An estimator name (the registry of estimation.estimators decides which exist).
ESTIMATOR = re.compile(r"[a-z][a-z0-9_-]{0,63}")


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN/inf as None and numpy values as Python ones (PostgreSQL's JSON
    refuses NaN)."""
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):
        return json_safe(obj.tolist())
    return obj


def check_match(pattern: re.Pattern, value: Any, field: str) -> str:
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise StoreInputError(f"{field} {value!r} must match {pattern.pattern}", field=field)
    return value


def check_range(value: Any, lo: float, hi: float, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
            math.isfinite(value) and lo < value < hi):
        raise StoreInputError(f"{field} must be a number in ({lo:g}, {hi:g}), got {value!r}",
                              field=field)
    return float(value)


def check_number(value: Any, field: str, *, optional: bool = True) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise StoreInputError(f"{field} must be a finite number, got {value!r}", field=field)
    return float(value)


def row(s: OrmSession, model: type, row_id: int, what: str, lock: bool = False) -> Any:
    """Row ``row_id`` of ``model`` (``lock``: SELECT ... FOR UPDATE); NotFound if absent."""
    found = s.get(model, row_id, with_for_update=lock)
    if found is None:
        raise NotFound(f"no {what} {row_id}")
    return found


class StoreBase:
    """One database. Thread-safe: every call takes a pooled connection of its own."""

    def __init__(self, engine: sa.Engine):
        self.engine = engine
        self._w = db.writer(engine)

    @contextmanager
    def read(self) -> Iterator[OrmSession]:
        with OrmSession(self.engine, expire_on_commit=False) as s, s.begin():
            yield s

    @contextmanager
    def write(self) -> Iterator[OrmSession]:
        with OrmSession(self._w, expire_on_commit=False) as s, s.begin():
            yield s

    def close(self) -> None:
        self.engine.dispose()

    @property
    def backend(self) -> str:
        return self.engine.dialect.name

    def _session_row(self, s: OrmSession, session_id: int, lock: bool = False) -> Session:
        return row(s, Session, session_id, "session", lock)
