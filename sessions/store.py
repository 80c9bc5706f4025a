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
"""

from __future__ import annotations

import math
import numbers
import os
import re
import socket
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from datetime import datetime, timedelta
from typing import Any

import numpy as np
import sqlalchemy as sa
from alembic.util.exc import CommandError
from sqlalchemy.orm import Session as OrmSession

from estimation.errors import ProfileError
from estimation.metrics import rmse, summarize, time_lag_s
from estimation.profile import Profile
from sessions import audit, db, samples
from sessions.errors import Conflict, NotFound, StoreError, StoreInputError
from sessions.models import (
    ROLES,
    SIDES,
    STATUSES,
    Chunk,
    Event,
    Metric,
    Phase,
    ProfileVersion,
    Robot,
    Session,
    Subject,
    User,
    utcnow,
)

ROBOT_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
MODE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}")
ESTIMATOR = re.compile(r"[a-z][a-z0-9_-]{0,63}")
#: Plausible ranges (exclusive) of a subject's anthropometrics.
BODY_MASS_KG = (2.0, 400.0)
FOOT_LENGTH_M = (0.1, 0.4)
SUBJECT_FIELDS = ("code", "body_mass_kg", "foot_length_m", "affected_side", "notes")
#: Session params for the worker rather than the estimator (server/live/store_link.py).
WORKER_PARAMS = ("active_torque_limit_nm", "max_active_torque_nm")
#: A live session whose recorder has not committed for this long is interrupted by recover().
STALE_AFTER_S = 30.0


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


def _check_match(pattern: re.Pattern, value: Any, field: str) -> str:
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise StoreInputError(f"{field} {value!r} must match {pattern.pattern}", field=field)
    return value


def _check_range(value: Any, lo: float, hi: float, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
            math.isfinite(value) and lo < value < hi):
        raise StoreInputError(f"{field} must be a number in ({lo:g}, {hi:g}), got {value!r}",
                              field=field)
    return float(value)


def _check_number(value: Any, field: str, *, optional: bool = True) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise StoreInputError(f"{field} must be a finite number, got {value!r}", field=field)
    return float(value)


def validate_subject(fields: Mapping[str, Any], *, partial: bool = False) -> dict[str, Any]:
    """Check subject fields (all required unless ``partial``; ``notes`` optional)."""
    unknown = set(fields) - set(SUBJECT_FIELDS)
    if unknown:
        name = sorted(unknown)[0]
        raise StoreInputError(f"unknown subject field {name!r}", field=name)
    out: dict[str, Any] = {}
    for name in SUBJECT_FIELDS:
        if name not in fields:
            if not partial and name != "notes":
                raise StoreInputError(f"subject field {name!r} is missing", field=name)
            continue
        v = fields[name]
        if name == "code":
            out[name] = _check_match(NAME, v, "code")
        elif name == "body_mass_kg":
            out[name] = _check_range(v, *BODY_MASS_KG, "body_mass_kg")
        elif name == "foot_length_m":
            out[name] = _check_range(v, *FOOT_LENGTH_M, "foot_length_m")
        elif name == "affected_side":
            if v not in SIDES:
                raise StoreInputError(f"affected_side must be one of {SIDES}, got {v!r}",
                                      field="affected_side")
            out[name] = v
        else:
            if not isinstance(v, str) or len(v) > 4000:
                raise StoreInputError("notes must be text of at most 4000 characters",
                                      field="notes")
            out[name] = v
    return out


def _check_estimator(name: str, params: Mapping[str, Any]) -> None:
    """Refuse an unknown estimator or parameter (estimation.estimators), by field."""
    from estimation.errors import ParameterError
    from estimation.estimators import ESTIMATOR_NAMES, resolve_params
    if name not in ESTIMATOR_NAMES:
        raise StoreInputError(f"unknown estimator {name!r}; choose one of "
                              f"{', '.join(ESTIMATOR_NAMES)}", field="estimator")
    for key in WORKER_PARAMS:
        if key in params and not 0.0 < float(params[key]) <= 1000.0:
            raise StoreInputError(f"params.{key} must be in (0, 1000] N m", field="params")
    try:
        resolve_params(name, {k: v for k, v in params.items() if k not in WORKER_PARAMS})
    except ParameterError as exc:
        raise StoreInputError(str(exc), field="params") from None


def _user(u: User) -> dict[str, Any]:
    return {"id": u.id, "username": u.username, "role": u.role, "disabled": u.disabled,
            "created_at": u.created_at}


def _subject(s: Subject) -> dict[str, Any]:
    return {"id": s.id, "code": s.code, "body_mass_kg": s.body_mass_kg,
            "foot_length_m": s.foot_length_m, "affected_side": s.affected_side,
            "notes": s.notes, "created_at": s.created_at, "updated_at": s.updated_at}


def _profile(p: ProfileVersion) -> dict[str, Any]:
    return {"id": p.id, "subject_id": p.subject_id, "robot_id": p.robot_id,
            "version": p.version, "profile": p.profile, "source": p.source,
            "recording": p.recording, "fit_quality": p.fit_quality,
            "created_by": p.created_by, "created_at": p.created_at}


def _row(s: OrmSession, model: type, row_id: int, what: str, lock: bool = False) -> Any:
    """Row ``row_id`` of ``model`` (``lock``: SELECT ... FOR UPDATE); NotFound if absent."""
    row = s.get(model, row_id, with_for_update=lock)
    if row is None:
        raise NotFound(f"no {what} {row_id}")
    return row


def _session(s: Session, profile: ProfileVersion | None) -> dict[str, Any]:
    return {"id": s.id, "subject_id": s.subject_id, "robot_id": s.robot_id,
            "estimator": s.estimator, "params": s.params, "profile_id": s.profile_id,
            "profile_version": profile.version if profile else None,
            "profile": profile.profile if profile else None,
            "status": s.status, "started_at": s.started_at, "ended_at": s.ended_at,
            "first_sample_t_s": s.first_sample_t_s, "last_sample_t_s": s.last_sample_t_s,
            "n_samples": s.n_samples}


def _phase(p: Phase) -> dict[str, Any]:
    return {"id": p.id, "index": p.index, "mode": p.mode, "k_v": p.k_v, "b_v": p.b_v,
            "t_start_s": p.t_start_s, "t_end_s": p.t_end_s}


def _event(e: Event) -> dict[str, Any]:
    return {"id": e.id, "kind": e.kind, "t_s": e.t_s, "payload": e.payload,
            "created_at": e.created_at, "created_by": e.created_by}


#: Phases longer than this (samples: 10 min at 2 kHz) get their lag from the middle window.
LAG_WINDOW_SAMPLES = 1_200_000


def _summary(data: Mapping[str, np.ndarray], idx: np.ndarray | None) -> dict[str, Any]:
    """estimation.metrics.summarize over ``idx`` (a phase), or overall without the lag.

    The lag of a phase longer than :data:`LAG_WINDOW_SAMPLES` comes from its middle
    window of that length (``lag_window_s`` says so): the cross-correlation over an hour
    costs more than the rest of the metrics together and a lag does not drift."""
    cols = ("t_s", "theta_rad", "tau_robot_nm", "tau_ankle_nm", "tau_passive_nm",
            "tau_active_nm", "tau_ext_nm")
    a = {c: np.asarray(data[c], dtype=float) if idx is None else
         np.asarray(data[c][idx], dtype=float) for c in cols}
    n = a["t_s"].size
    direct = idx is not None and n <= LAG_WINDOW_SAMPLES
    with warnings.catch_warnings():  # all-NaN channels give None metrics
        warnings.simplefilter("ignore", RuntimeWarning)
        overall = summarize(a["t_s"], a["theta_rad"], a["tau_robot_nm"], a["tau_ankle_nm"],
                            a["tau_passive_nm"], a["tau_active_nm"],
                            tau_ext_nm=a["tau_ext_nm"] if direct else None)["overall"]
        out = {k: v for k, v in overall.items() if k != "phase"}
        if not direct:
            value = rmse(a["tau_ankle_nm"], a["tau_ext_nm"])
            out["rmse_nm"] = value if math.isfinite(value) else None
            out["lag_s"] = None
            if idx is not None and out["rmse_nm"] is not None:
                mid = slice((n - LAG_WINDOW_SAMPLES) // 2, (n + LAG_WINDOW_SAMPLES) // 2)
                dt = float(np.median(np.diff(a["t_s"][mid])))
                lag = time_lag_s(a["tau_ankle_nm"][mid], a["tau_ext_nm"][mid], dt)
                out["lag_s"] = lag if math.isfinite(lag) else None
                out["lag_window_s"] = LAG_WINDOW_SAMPLES * dt
    return out


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Store:
    """One database. Thread-safe: every call takes a pooled connection of its own."""

    def __init__(self, engine: sa.Engine):
        self.engine = engine
        self._w = db.writer(engine)

    # -- plumbing -------------------------------------------------------------------------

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

    def audit(self, user: Any | None, action: str, target: str,
              detail: dict[str, Any] | None = None) -> None:
        with self.write() as s:
            audit.record(s, user, action, target, detail)

    def audit_entries(self, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]:
        with self.read() as s:
            return audit.entries(s, limit, offset)

    # -- users ----------------------------------------------------------------------------

    def create_user(self, username: str, password_hash: str, role: str) -> dict[str, Any]:
        _check_match(NAME, username, "username")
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
            u = _row(s, User, user_id, "user")
            return _user(u)

    def user_credentials(self, username: str) -> tuple[dict[str, Any], str] | None:
        """The user and its password hash, or None (for the login route only)."""
        with self.read() as s:
            u = s.scalar(sa.select(User).where(User.username == username))
            return None if u is None else (_user(u), u.password_hash)

    def set_password_hash(self, user_id: int, password_hash: str) -> None:
        with self.write() as s:
            u = _row(s, User, user_id, "user")
            u.password_hash = password_hash

    def list_users(self) -> list[dict[str, Any]]:
        with self.read() as s:
            return [_user(u) for u in s.scalars(sa.select(User).order_by(User.id))]

    def set_user_disabled(self, user_id: int, disabled: bool, by: Any = None) -> dict[str, Any]:
        with self.write() as s:
            u = _row(s, User, user_id, "user")
            u.disabled = disabled
            audit.record(s, by, "disable" if disabled else "enable", f"user:{user_id}")
            return _user(u)

    # -- login backoff --------------------------------------------------------------------

    def login_locked_for_s(self, keys: list[str]) -> float:
        with self.read() as s:
            return audit.locked_for_s(s, keys)

    def login_failed(self, keys: list[tuple[str, audit.BackoffPolicy]]) -> None:
        with self.write() as s:
            audit.failed(s, keys)

    def login_succeeded(self, keys: list[str]) -> None:
        with self.write() as s:
            audit.succeeded(s, keys)

    # -- subjects -------------------------------------------------------------------------

    def create_subject(self, fields: Mapping[str, Any], by: Any = None) -> dict[str, Any]:
        values = validate_subject(fields)
        with self.write() as s:
            if s.scalar(sa.select(Subject.id).where(Subject.code == values["code"])):
                raise Conflict("a subject with this code already exists")
            subj = Subject(**{"notes": "", **values})
            s.add(subj)
            s.flush()
            audit.record(s, by, "create", f"subject:{subj.id}")
            return _subject(subj)

    def get_subject(self, subject_id: int) -> dict[str, Any]:
        with self.read() as s:
            subj = _row(s, Subject, subject_id, "subject")
            return _subject(subj)

    def list_subjects(self, limit: int = 1000, offset: int = 0) -> list[dict[str, Any]]:
        with self.read() as s:
            q = sa.select(Subject).order_by(Subject.id).limit(limit).offset(offset)
            return [_subject(x) for x in s.scalars(q)]

    def update_subject(self, subject_id: int, changes: Mapping[str, Any],
                       by: Any = None) -> dict[str, Any]:
        values = validate_subject(changes, partial=True)
        with self.write() as s:
            subj = _row(s, Subject, subject_id, "subject", lock=True)
            if "code" in values and values["code"] != subj.code and s.scalar(
                    sa.select(Subject.id).where(Subject.code == values["code"])):
                raise Conflict("a subject with this code already exists")
            for k, v in values.items():
                setattr(subj, k, v)
            subj.updated_at = utcnow()
            audit.record(s, by, "update", f"subject:{subject_id}", {"fields": sorted(values)})
            return _subject(subj)

    # -- robots ---------------------------------------------------------------------------

    def ensure_robot(self, robot_id: str, name: str = "") -> dict[str, Any]:
        _check_match(ROBOT_ID, robot_id, "robot_id")
        with self.write() as s:
            r = s.get(Robot, robot_id)
            if r is None:
                r = Robot(id=robot_id, name=name)
                s.add(r)
            return {"id": r.id, "name": r.name}

    def list_robots(self) -> list[dict[str, Any]]:
        with self.read() as s:
            rows = s.scalars(sa.select(Robot).order_by(Robot.id))
            return [{"id": r.id, "name": r.name, "created_at": r.created_at} for r in rows]

    # -- profiles -------------------------------------------------------------------------

    def add_profile(self, subject_id: int, robot_id: str, profile: Mapping[str, Any],
                    source: str = "manual", recording: Mapping[str, Any] | None = None,
                    fit_quality: Mapping[str, Any] | None = None,
                    by: Any = None) -> dict[str, Any]:
        """Store a new version (1, 2, ...) of the subject's profile on ``robot_id``."""
        try:
            checked = Profile.from_dict(profile).to_dict()
        except ProfileError as exc:
            raise StoreInputError(str(exc), field="profile") from None
        self.ensure_robot(robot_id)
        with self.write() as s:
            _row(s, Subject, subject_id, "subject")
            last = s.scalar(sa.select(sa.func.max(ProfileVersion.version))
                            .where(ProfileVersion.subject_id == subject_id,
                                   ProfileVersion.robot_id == robot_id))
            p = ProfileVersion(subject_id=subject_id, robot_id=robot_id,
                               version=(last or 0) + 1, profile=checked, source=source,
                               recording=json_safe(recording) if recording else None,
                               fit_quality=json_safe(fit_quality) if fit_quality else None,
                               created_by=getattr(by, "id", None))
            s.add(p)
            s.flush()
            audit.record(s, by, "create", f"subject:{subject_id}",
                         {"profile": p.id, "robot_id": robot_id, "version": p.version})
            return _profile(p)

    def list_profiles(self, subject_id: int, robot_id: str | None = None) -> list[dict[str, Any]]:
        with self.read() as s:
            _row(s, Subject, subject_id, "subject")
            q = sa.select(ProfileVersion).where(ProfileVersion.subject_id == subject_id)
            if robot_id is not None:
                q = q.where(ProfileVersion.robot_id == robot_id)
            q = q.order_by(ProfileVersion.robot_id, ProfileVersion.version)
            return [_profile(p) for p in s.scalars(q)]

    def get_profile(self, subject_id: int, robot_id: str,
                    version: int | None = None) -> dict[str, Any]:
        """One version, or the latest when ``version`` is None."""
        with self.read() as s:
            p = self._profile_row(s, subject_id, robot_id, version)
            return _profile(p)

    @staticmethod
    def _profile_row(s: OrmSession, subject_id: int, robot_id: str,
                     version: int | None) -> ProfileVersion:
        q = sa.select(ProfileVersion).where(ProfileVersion.subject_id == subject_id,
                                            ProfileVersion.robot_id == robot_id)
        if version is not None:
            q = q.where(ProfileVersion.version == version)
        p = s.scalar(q.order_by(ProfileVersion.version.desc()).limit(1))
        if p is None:
            what = f"version {version}" if version is not None else "any version"
            raise NotFound(f"no profile ({what}) for subject {subject_id} on {robot_id!r}")
        return p

    # -- sessions -------------------------------------------------------------------------

    def start_session(self, subject_id: int, robot_id: str, estimator: str,
                      params: Mapping[str, Any] | None = None,
                      profile_version: int | None = None, by: Any = None) -> dict[str, Any]:
        """A live session on ``robot_id``; :class:`Conflict` if the robot already has one.

        ``profile_version`` picks the subject's profile on that robot (None: the latest,
        or none if the subject has no profile there).
        """
        _check_match(ESTIMATOR, estimator, "estimator")
        params = dict(params or {})
        for k, v in params.items():
            if not isinstance(k, str) or len(k) > 64:
                raise StoreInputError(f"parameter name {k!r} is invalid", field="params")
            _check_number(v, f"params.{k}", optional=False)
        _check_estimator(estimator, params)
        self.ensure_robot(robot_id)
        try:
            with self.write() as s:
                _row(s, Subject, subject_id, "subject")
                live = s.scalar(sa.select(Session.id).where(Session.robot_id == robot_id,
                                                            Session.status == "live"))
                if live is not None:
                    raise Conflict(f"robot {robot_id!r} already has a live session ({live})")
                profile = None
                try:
                    profile = self._profile_row(s, subject_id, robot_id, profile_version)
                except NotFound:
                    if profile_version is not None:
                        raise
                sess = Session(subject_id=subject_id, robot_id=robot_id, estimator=estimator,
                               params=params, profile_id=profile.id if profile else None,
                               status="live", n_samples=0, metrics_stale=False,
                               created_by=getattr(by, "id", None))
                s.add(sess)
                s.flush()
                audit.record(s, by, "start", f"session:{sess.id}",
                             {"subject_id": subject_id, "robot_id": robot_id})
                return _session(sess, profile)
        except sa.exc.IntegrityError:
            raise Conflict(f"robot {robot_id!r} already has a live session") from None

    def _session_row(self, s: OrmSession, session_id: int, lock: bool = False) -> Session:
        return _row(s, Session, session_id, "session", lock)

    def session_info(self, session_id: int) -> dict[str, Any]:
        with self.read() as s:
            sess = self._session_row(s, session_id)
            return _session(sess, s.get(ProfileVersion, sess.profile_id)
                            if sess.profile_id else None)

    def live_session_for_robot(self, robot_id: str) -> dict[str, Any] | None:
        """The robot's live session (estimator, params, profile JSON) or None."""
        with self.read() as s:
            sess = s.scalar(sa.select(Session).where(Session.robot_id == robot_id,
                                                     Session.status == "live"))
            if sess is None:
                return None
            return _session(sess, s.get(ProfileVersion, sess.profile_id)
                            if sess.profile_id else None)

    def get_session(self, session_id: int, compute_stale: bool = True) -> dict[str, Any]:
        """Session info with its phases, events and metrics (stale metrics recomputed)."""
        if compute_stale:
            with self.read() as s:
                stale = self._session_row(s, session_id).metrics_stale
            if stale:
                self.compute_metrics(session_id)
        with self.read() as s:
            sess = self._session_row(s, session_id)
            out = _session(sess, s.get(ProfileVersion, sess.profile_id)
                           if sess.profile_id else None)
            out["phases"] = [_phase(p) for p in s.scalars(
                sa.select(Phase).where(Phase.session_id == session_id).order_by(Phase.index))]
            out["events"] = [_event(e) for e in s.scalars(
                sa.select(Event).where(Event.session_id == session_id).order_by(Event.id))]
            out["metrics"] = self._metrics(s, session_id)
            return out

    @staticmethod
    def _metrics(s: OrmSession, session_id: int) -> list[dict[str, Any]]:
        rows = s.execute(sa.select(Metric, Phase.index)
                         .outerjoin(Phase, Metric.phase_id == Phase.id)
                         .where(Metric.session_id == session_id).order_by(Metric.id)).all()
        return [{"phase_id": m.phase_id, "phase_index": idx, "label": m.label, **m.values}
                for m, idx in rows]

    def list_sessions(self, subject_id: int | None = None, status: str | None = None,
                      since: datetime | None = None, until: datetime | None = None,
                      robot_id: str | None = None, limit: int = 100,
                      offset: int = 0) -> list[dict[str, Any]]:
        if status is not None and status not in STATUSES:
            raise StoreInputError(f"status must be one of {STATUSES}", field="status")
        with self.read() as s:
            q = sa.select(Session, ProfileVersion).outerjoin(
                ProfileVersion, Session.profile_id == ProfileVersion.id)
            if subject_id is not None:
                q = q.where(Session.subject_id == subject_id)
            if status is not None:
                q = q.where(Session.status == status)
            if robot_id is not None:
                q = q.where(Session.robot_id == robot_id)
            if since is not None:
                q = q.where(Session.started_at >= since)
            if until is not None:
                q = q.where(Session.started_at <= until)
            q = q.order_by(Session.started_at.desc(), Session.id.desc()).limit(limit).offset(offset)
            return [_session(x, p) for x, p in s.execute(q).all()]

    def stop_session(self, session_id: int, by: Any = None) -> dict[str, Any]:
        """Complete a session (live or interrupted), close its last phase, compute metrics."""
        with self.write() as s:
            sess = self._session_row(s, session_id, lock=True)
            if sess.status == "completed":
                raise Conflict(f"session {session_id} is already completed")
            sess.status = "completed"
            sess.ended_at = utcnow()
            last = s.scalar(sa.select(Phase).where(Phase.session_id == session_id,
                                                   Phase.t_end_s.is_(None)))
            if last is not None and sess.last_sample_t_s is not None:
                last.t_end_s = max(last.t_start_s, sess.last_sample_t_s)
            audit.record(s, by, "stop", f"session:{session_id}")
        self.compute_metrics(session_id)
        return self.get_session(session_id, compute_stale=False)

    def mark_interrupted(self, session_id: int, last_sample_t_s: float | None = None,
                         reason: str = "") -> None:
        """A live session whose stream broke off: status ``interrupted`` (worker or recover)."""
        with self.write() as s:
            sess = self._session_row(s, session_id, lock=True)
            if sess.status != "live":
                return
            if last_sample_t_s is not None:
                sess.last_sample_t_s = max(sess.last_sample_t_s or -math.inf,
                                           float(last_sample_t_s))
            sess.status = "interrupted"
            sess.recorder_pid = None
            s.add(Event(session_id=session_id, kind="interrupted", t_s=sess.last_sample_t_s,
                        payload={"reason": reason} if reason else {}))

    def mark_resumed(self, session_id: int, by: Any = None) -> dict[str, Any]:
        """An interrupted session goes live again (:class:`Conflict` if the robot is busy)."""
        try:
            with self.write() as s:
                sess = self._session_row(s, session_id, lock=True)
                if sess.status == "completed":
                    raise Conflict(f"session {session_id} is completed")
                if sess.status == "interrupted":
                    other = s.scalar(sa.select(Session.id).where(
                        Session.robot_id == sess.robot_id, Session.status == "live"))
                    if other is not None:
                        raise Conflict(f"robot {sess.robot_id!r} has another live session")
                    sess.status = "live"
                    s.add(Event(session_id=session_id, kind="resumed", t_s=sess.last_sample_t_s,
                                payload={}, created_by=getattr(by, "id", None)))
        except sa.exc.IntegrityError:
            raise Conflict("the robot has another live session") from None
        return self.session_info(session_id)

    def add_event(self, session_id: int, kind: str, t_s: float | None = None,
                  payload: Mapping[str, Any] | None = None, by: Any = None) -> dict[str, Any]:
        """A mark, an alert, ... (``kind`` like ``mark`` or ``alert``; ``payload`` JSON)."""
        _check_match(MODE, kind, "kind")
        t_s = _check_number(t_s, "t_s")
        with self.write() as s:
            self._session_row(s, session_id)
            e = Event(session_id=session_id, kind=kind, t_s=t_s, payload=json_safe(payload or {}),
                      created_by=getattr(by, "id", None))
            s.add(e)
            s.flush()
            return _event(e)

    def add_phase(self, session_id: int, mode: str, t_s: float | None = None,
                  k_v: float | None = None, b_v: float | None = None,
                  by: Any = None) -> dict[str, Any]:
        """Start a phase at sample time ``t_s`` (default: the last stored sample), ending the
        previous one there; the previous phase's metrics are computed now."""
        _check_match(MODE, mode, "mode")
        t_s = _check_number(t_s, "t_s")
        k_v = _check_number(k_v, "k_v")
        b_v = _check_number(b_v, "b_v")
        for name, v in (("k_v", k_v), ("b_v", b_v)):
            if v is not None and not 0.0 <= v <= 10000.0:
                raise StoreInputError(f"{name} must be in [0, 10000], got {v!r}", field=name)
        with self.write() as s:
            sess = self._session_row(s, session_id, lock=True)
            if sess.status == "completed":
                raise Conflict(f"session {session_id} is completed")
            if t_s is None:
                t_s = sess.last_sample_t_s if sess.last_sample_t_s is not None else 0.0
            prev = s.scalar(sa.select(Phase).where(Phase.session_id == session_id)
                            .order_by(Phase.index.desc()).limit(1))
            if prev is not None and t_s < prev.t_start_s:
                raise StoreInputError(f"t_s {t_s!r} is before the start of the current phase "
                                      f"({prev.t_start_s!r})", field="t_s")
            if prev is not None and prev.t_end_s is None:
                prev.t_end_s = t_s
            p = Phase(session_id=session_id, index=(prev.index + 1) if prev else 0, mode=mode,
                      k_v=k_v, b_v=b_v, t_start_s=t_s)
            s.add(p)
            s.flush()
            audit.record(s, by, "phase", f"session:{session_id}", {"mode": mode, "t_s": t_s})
            out = _phase(p)
        if prev is not None:
            self.compute_metrics(session_id)
        return out

    # -- samples --------------------------------------------------------------------------

    def recorder(self, session_id: int, **kwargs):
        from sessions.recorder import Recorder
        return Recorder(self, session_id, **kwargs)

    def read_samples(self, session_id: int, t0: float | None = None,
                     t1: float | None = None) -> dict[str, np.ndarray]:
        """All stored samples in ``[t0, t1]`` (``seq``, ``t_s``, channels) plus ``phase``."""
        with self.engine.connect() as conn:
            self._check_session(conn, session_id)
            data = samples.read(conn, session_id, t0, t1)
            data["phase"] = samples.phase_labels(data["t_s"], samples.phase_table(conn, session_id))
        return data

    def iter_samples(self, session_id: int, t0: float | None = None, t1: float | None = None
                     ) -> Iterator[dict[str, np.ndarray]]:
        """Like :meth:`read_samples` in batches of about a minute (for streaming exports),
        with the phase as ``phase_code`` (index into ``phase_names``, -1 for none)."""
        with self.engine.connect() as conn:
            self._check_session(conn, session_id)
            phases = samples.phase_table(conn, session_id)
            names = [p[1] for p in phases]
            for batch in samples.iter_batches(conn, session_id, t0, t1):
                # phase as codes into names (-1: none); exports.format_rows reads these
                batch["phase_code"] = samples.phase_index(batch["t_s"], phases)
                batch["phase_names"] = names
                yield batch

    def decimated_samples(self, session_id: int, max_points: int, t0: float | None = None,
                          t1: float | None = None) -> dict[str, np.ndarray]:
        """At most ``max_points`` rows over ``[t0, t1]`` keeping every channel's min and max
        per bucket (see :mod:`sessions.samples`), read batch by batch; plus ``phase`` and
        ``decimated`` (a bool: False when the range had at most ``max_points`` samples)."""
        with self.engine.connect() as conn:
            self._check_session(conn, session_id)
            q = sa.select(sa.func.coalesce(sa.func.sum(Chunk.n), 0)).where(
                Chunk.session_id == session_id)
            if t1 is not None:
                q = q.where(Chunk.t0_s <= t1)
            if t0 is not None:
                q = q.where(Chunk.t1_s >= t0)
            n_total = int(conn.scalar(q))
            data: dict[str, Any] = samples.decimate_stream(
                samples.iter_batches(conn, session_id, t0, t1), n_total, max_points)
            data["decimated"] = n_total > max_points
            data["phase"] = samples.phase_labels(data["t_s"], samples.phase_table(conn,
                                                                                  session_id))
        return data

    def phases(self, session_id: int) -> list[tuple[int, str, float, float]]:
        """``(index, mode, t_start_s, t_end_s)`` per phase (see sessions.samples)."""
        with self.engine.connect() as conn:
            return samples.phase_table(conn, session_id)

    @staticmethod
    def _check_session(conn: sa.Connection, session_id: int) -> None:
        if conn.scalar(sa.select(Session.id).where(Session.id == session_id)) is None:
            raise NotFound(f"no session {session_id}")

    def storage_bytes(self, session_id: int) -> int:
        with self.read() as s:
            return int(s.scalar(sa.select(sa.func.coalesce(sa.func.sum(
                sa.func.length(Chunk.data)), 0)).where(Chunk.session_id == session_id)))

    def progress(self, subject_id: int) -> list[dict[str, Any]]:
        """Every session of a subject, oldest first, with phases, events and metrics."""
        self.get_subject(subject_id)
        with self.read() as s:
            ids = s.scalars(sa.select(Session.id).where(Session.subject_id == subject_id)
                            .order_by(Session.started_at, Session.id)).all()
        return [self.get_session(i) for i in ids]

    # -- metrics --------------------------------------------------------------------------

    def compute_metrics(self, session_id: int) -> list[dict[str, Any]]:
        """Compute the metrics of closed phases (estimation.metrics.summarize, per phase).

        While the session runs, a phase closed by the next one is computed once, from
        what has been recorded by then. Once the session is completed (or data came in
        after it: ``metrics_stale``), every phase is recomputed from all its samples and
        the session's overall row (``label`` "all") is added; the overall row has no
        ``lag_s`` (a lag across phases of different impedance is not one number).
        """
        with self.read() as s:
            sess = self._session_row(s, session_id)
            completed = sess.status == "completed"
            full = completed or sess.metrics_stale
            phase_rows = list(s.scalars(sa.select(Phase).where(Phase.session_id == session_id)
                                        .order_by(Phase.index)))
            have = set(s.scalars(sa.select(Metric.phase_id).where(
                Metric.session_id == session_id, Metric.phase_id.is_not(None))))
        phases = [(p.index, p.mode, p.t_start_s, math.inf if p.t_end_s is None else p.t_end_s)
                  for p in phase_rows]
        closed = [k for k, p in enumerate(phase_rows) if completed or p.t_end_s is not None]
        todo = closed if full else [k for k in closed if phase_rows[k].id not in have]
        if not todo and not completed:
            with self.read() as s:
                return self._metrics(s, session_id)
        with self.engine.connect() as conn:
            if completed:
                data = samples.read(conn, session_id)
            else:
                lo = min(phases[k][2] for k in todo)
                hi = max(phases[k][3] for k in todo)
                data = samples.read(conn, session_id, lo, None if math.isinf(hi) else hi)
        where = samples.phase_index(data["t_s"], phases)
        new: list[Metric] = []
        for k in todo:
            idx = np.flatnonzero(where == k)
            if idx.size:
                p = phase_rows[k]
                new.append(Metric(session_id=session_id, phase_id=p.id, label=p.mode,
                                  values=_summary(data, idx)))
        if completed and data["t_s"].size:
            new.append(Metric(session_id=session_id, phase_id=None, label="all",
                              values=_summary(data, None)))
        with self.write() as s:
            q = sa.delete(Metric).where(Metric.session_id == session_id)
            if not full:
                q = q.where(Metric.phase_id.in_([phase_rows[k].id for k in todo]))
            s.execute(q)
            s.add_all(new)
            sess = self._session_row(s, session_id, lock=True)
            sess.metrics_stale = False
            s.flush()
            return self._metrics(s, session_id)

    # -- recovery -------------------------------------------------------------------------

    def recover(self, stale_after_s: float = STALE_AFTER_S) -> list[int]:
        """Mark live sessions whose recorder died as ``interrupted``; return their ids.

        A recorder on this host whose process is gone is dead at once; any other
        recorder is dead when it has not committed for ``stale_after_s``. Live sessions
        that no recorder has claimed yet are left alone.
        """
        host = socket.gethostname()
        now = utcnow()
        dead: list[tuple[int, float | None]] = []
        with self.read() as s:
            for sess in s.scalars(sa.select(Session).where(Session.status == "live",
                                                           Session.recorder_pid.is_not(None))):
                gone = sess.recorder_host == host and not _pid_alive(sess.recorder_pid)
                beat = sess.recorder_heartbeat_at
                stale = beat is not None and now - beat > timedelta(seconds=stale_after_s)
                if gone or stale:
                    dead.append((sess.id, sess.last_sample_t_s))
        for sid, last in dead:
            self.mark_interrupted(sid, last, reason="recorder stopped")
        return [sid for sid, _ in dead]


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
