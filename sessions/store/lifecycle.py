"""Sessions and their timeline: start, stop, interrupt and resume; phases and events.

A robot has at most one live session (a partial unique index backs the check). A
phase starts at a sample time and ends where the next one starts; closing a phase
computes its metrics (:mod:`sessions.store.metrics`). Events (marks, alerts, the
``interrupted``/``resumed`` transitions) are timestamped on the same sample clock.
Methods here call across concerns of the composed :class:`~sessions.store.Store`:
``ensure_robot`` and ``_profile_row`` (subjects), ``compute_metrics`` and ``_metrics``
(metrics).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from sessions import audit
from sessions.errors import Conflict, NotFound, StoreInputError
from sessions.ids import MODE_RE
from sessions.models import STATUSES, Event, Phase, ProfileVersion, Session, Subject, utcnow
from sessions.store.base import (
    ESTIMATOR,
    StoreBase,
    check_match,
    check_number,
    json_safe,
    row,
)
from sessions.store.metrics_stream import SYNC_METRICS_SAMPLES, compute_later

#: Session params for the worker rather than the estimator (server/live/store_link.py).
WORKER_PARAMS = ("active_torque_limit_nm", "max_active_torque_nm", "max_kv_nm_per_rad")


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


class LifecycleMixin(StoreBase):
    """Sessions, phases and events."""

    # -- sessions -------------------------------------------------------------------------

    def start_session(self, subject_id: int, robot_id: str, estimator: str,
                      params: Mapping[str, Any] | None = None,
                      profile_version: int | None = None, by: Any = None) -> dict[str, Any]:
        """A live session on ``robot_id``; :class:`Conflict` if the robot already has one.

        ``profile_version`` picks the subject's profile on that robot (None: the latest,
        or none if the subject has no profile there).
        """
        check_match(ESTIMATOR, estimator, "estimator")
        params = dict(params or {})
        for k, v in params.items():
            if not isinstance(k, str) or len(k) > 64:
                raise StoreInputError(f"parameter name {k!r} is invalid", field="params")
            check_number(v, f"params.{k}", optional=False)
        _check_estimator(estimator, params)
        self.ensure_robot(robot_id)
        try:
            with self.write() as s:
                row(s, Subject, subject_id, "subject")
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

    def list_sessions(self, subject_id: int | None = None, status: str | None = None,
                      since: datetime | None = None, until: datetime | None = None,
                      robot_id: str | None = None, limit: int = 100,
                      offset: int = 0, subject_code: str | None = None) -> list[dict[str, Any]]:
        """Sessions, newest first, filtered (see :meth:`count_sessions`: the same filters)."""
        with self.read() as s:
            q = sa.select(Session, ProfileVersion).outerjoin(
                ProfileVersion, Session.profile_id == ProfileVersion.id)
            q = _session_filters(q, subject_id, status, since, until, robot_id, subject_code)
            q = q.order_by(Session.started_at.desc(), Session.id.desc()).limit(limit).offset(offset)
            return [_session(x, p) for x, p in s.execute(q).all()]

    def count_sessions(self, subject_id: int | None = None, status: str | None = None,
                       since: datetime | None = None, until: datetime | None = None,
                       robot_id: str | None = None, subject_code: str | None = None) -> int:
        """How many sessions :meth:`list_sessions` would list with no limit."""
        with self.read() as s:
            q = _session_filters(sa.select(sa.func.count()).select_from(Session), subject_id,
                                 status, since, until, robot_id, subject_code)
            return int(s.scalar(q) or 0)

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
            # Stop answers at once: a long session's metrics are computed off the request
            # in bounded memory (sessions/store/metrics_stream.py); a read before they are
            # done computes them (metrics_stale).
            later = (sess.n_samples or 0) > SYNC_METRICS_SAMPLES
            if later:
                sess.metrics_stale = True
        if later:
            compute_later(self, session_id)
        else:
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

    # -- events and phases ----------------------------------------------------------------

    def add_event(self, session_id: int, kind: str, t_s: float | None = None,
                  payload: Mapping[str, Any] | None = None, by: Any = None) -> dict[str, Any]:
        """A mark, an alert, ... (``kind`` like ``mark`` or ``alert``; ``payload`` JSON).

        A completed session is read-only (:class:`Conflict`): what was recorded, marked and
        alerted is the record a clinician reads and exports; nothing joins it later (a late
        alert of a worker that has not yet seen the stop is refused too)."""
        check_match(MODE_RE, kind, "kind")
        t_s = check_number(t_s, "t_s")
        with self.write() as s:
            sess = self._session_row(s, session_id, lock=True)
            if sess.status == "completed":
                raise Conflict(f"session {session_id} is completed and read-only: no new "
                               f"{kind} can be added")
            e = Event(session_id=session_id, kind=kind, t_s=t_s, payload=json_safe(payload or {}),
                      created_by=getattr(by, "id", None))
            s.add(e)
            s.flush()
            return _event(e)

    def add_amendment(self, session_id: int, text: str, t_s: float | None = None,
                      by: Any = None) -> dict[str, Any]:
        """An amendment to a completed session, as a separate, audited record (an event of
        kind ``amendment``: its text, author and time); the session's own record (samples,
        phases, marks, alerts, metrics) stays as it was. Only a completed session takes
        one (:class:`Conflict` otherwise: a running session takes marks)."""
        t_s = check_number(t_s, "t_s")
        if not isinstance(text, str) or not text.strip() or len(text) > 2000:
            raise StoreInputError("text: 1 to 2000 characters, not only spaces", field="text")
        with self.write() as s:
            sess = self._session_row(s, session_id, lock=True)
            if sess.status != "completed":
                raise Conflict(f"session {session_id} is {sess.status}: amend a completed "
                               "session only (a running one takes marks)")
            e = Event(session_id=session_id, kind="amendment", t_s=t_s,
                      payload={"text": text}, created_by=getattr(by, "id", None))
            s.add(e)
            s.flush()
            audit.record(s, by, "amend", f"session:{session_id}", {"event": e.id, "t_s": t_s})
            return _event(e)

    def add_phase(self, session_id: int, mode: str, t_s: float | None = None,
                  k_v: float | None = None, b_v: float | None = None,
                  by: Any = None) -> dict[str, Any]:
        """Start a phase at sample time ``t_s`` (default: the last stored sample), ending the
        previous one there; the previous phase's metrics are computed now."""
        check_match(MODE_RE, mode, "mode")
        t_s = check_number(t_s, "t_s")
        k_v = check_number(k_v, "k_v")
        b_v = check_number(b_v, "b_v")
        for name, v in (("k_v", k_v), ("b_v", b_v)):
            if v is not None and not 0.0 <= v <= 10000.0:
                raise StoreInputError(f"{name} must be in [0, 10000], got {v!r}", field=name)
        with self.write() as s:
            sess = self._session_row(s, session_id, lock=True)
            if sess.status == "completed":
                raise Conflict(f"session {session_id} is completed and read-only: no new "
                               "phase can be marked")
            if t_s is None:
                t_s = sess.last_sample_t_s if sess.last_sample_t_s is not None else 0.0
            prev = s.scalar(sa.select(Phase).where(Phase.session_id == session_id)
                            .order_by(Phase.index.desc()).limit(1))
            if prev is not None and t_s < prev.t_start_s:
                # a conflict with the session's state (409), not a malformed value (422)
                raise Conflict(f"t_s {t_s!r} is before the start of the current phase "
                               f"({prev.t_start_s!r})")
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


def _session_filters(q, subject_id, status, since, until, robot_id, subject_code):
    """The list's filters on a select of sessions (one home for the list and its count)."""
    if status is not None and status not in STATUSES:
        raise StoreInputError(f"status must be one of {STATUSES}", field="status")
    if subject_id is not None:
        q = q.where(Session.subject_id == subject_id)
    if subject_code is not None:
        q = q.where(Session.subject_id.in_(sa.select(Subject.id)
                                           .where(Subject.code == subject_code)))
    if status is not None:
        q = q.where(Session.status == status)
    if robot_id is not None:
        q = q.where(Session.robot_id == robot_id)
    if since is not None:
        q = q.where(Session.started_at >= since)
    if until is not None:
        q = q.where(Session.started_at <= until)
    return q
