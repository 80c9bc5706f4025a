"""The sessions store: users, subjects, robots, profiles, sessions, phases, events,
samples, metrics and the audit log, on SQLite (a file in the data folder) or PostgreSQL.

::

    store = open_store(data_dir="data")          # or database_url="postgresql+psycopg://..."
    subject = store.create_subject({"code": "S01", "body_mass_kg": 70, "foot_length_m": 0.26,
                                    "affected_side": "left"})
    store.add_profile(subject["id"], "robot-1", profile_dict, source="manual")
    sess = store.start_session(subject["id"], "robot-1", "kalman", {})
    with store.recorder(sess["id"]) as rec:      # the estimation worker's side
        rec.append(seq, samples, estimates)
    store.stop_session(sess["id"])               # computes the per-phase metrics

Every method opens and commits its own transaction and returns plain dicts (JSON-ready
but for datetimes). Bad input raises :class:`StoreInputError` naming the field, a
missing record :class:`NotFound`, a conflicting one :class:`Conflict`.

:class:`Store` is one class composed of a mixin per concern, one module each:

- :mod:`~sessions.store.base`: the engine, the read/write transactions, the input checks;
- :mod:`~sessions.store.users`: users, login backoff, audit log;
- :mod:`~sessions.store.tokens`: token revocation (a token version per user);
- :mod:`~sessions.store.subjects`: subjects, robots, versioned profiles;
- :mod:`~sessions.store.lifecycle`: sessions (start, stop, interrupt, resume), phases, events;
- :mod:`~sessions.store.readings`: the recorder and the sample reads;
- :mod:`~sessions.store.metrics`: the per-phase and per-session metrics;
- :mod:`~sessions.store.recovery`: sessions left live by a dead recorder;
- :mod:`~sessions.store.handover`: what a worker taking over a robot reads;
- :mod:`~sessions.store.jobs`: identification jobs (state, progress, result);
- :mod:`~sessions.store.robot_checks`: the daily robot checks, versioned per robot.
"""

from __future__ import annotations

import os

import sqlalchemy as sa
from alembic.util.exc import CommandError

from sessions import db
from sessions.errors import Conflict, NotFound, StoreError, StoreInputError
from sessions.store.base import json_safe
from sessions.store.handover import HandoverMixin
from sessions.store.jobs import JobsMixin
from sessions.store.lifecycle import WORKER_PARAMS, LifecycleMixin
from sessions.store.metrics import LAG_WINDOW_SAMPLES, MetricsMixin
from sessions.store.readings import ReadingsMixin
from sessions.store.recovery import STALE_AFTER_S, RecoveryMixin
from sessions.store.robot_checks import RobotChecksMixin
from sessions.store.subjects import (
    BODY_MASS_KG,
    FOOT_LENGTH_M,
    SUBJECT_FIELDS,
    SubjectsMixin,
    validate_subject,
)
from sessions.store.tokens import TokensMixin
from sessions.store.users import UsersMixin

__all__ = [
    "BODY_MASS_KG", "FOOT_LENGTH_M", "LAG_WINDOW_SAMPLES", "STALE_AFTER_S", "SUBJECT_FIELDS",
    "WORKER_PARAMS", "Conflict", "NotFound", "Store", "StoreError", "StoreInputError",
    "json_safe", "open_store", "validate_subject",
]


class Store(UsersMixin, TokensMixin, SubjectsMixin, LifecycleMixin, ReadingsMixin, MetricsMixin,
            RecoveryMixin, HandoverMixin, JobsMixin, RobotChecksMixin):
    """One database. Thread-safe: every call takes a pooled connection of its own."""


def open_store(data_dir: str | os.PathLike | None = None, database_url: str | None = None,
               *, recover: bool = True, migrate: bool = True) -> Store:
    """Open (and create or upgrade) the store; see :func:`sessions.db.database_url`."""
    url = db.database_url(data_dir, database_url)
    engine = db.make_engine(url)
    try:
        if migrate:
            db.migrate(engine)
    except CommandError as exc:
        engine.dispose()
        raise StoreError(f"cannot upgrade the store (made by a newer Talus?): {exc}") from None
    except sa.exc.OperationalError as exc:
        engine.dispose()
        raise StoreError(f"cannot open the store at {engine.url!r}: {exc.orig}") from None
    store = Store(engine)
    if recover:
        store.recover()
    return store
