"""Sessions: list, detail (phases, events, metrics), samples export, live control.

Live control only writes the store; the estimation worker learns of a live session
by polling :meth:`sessions.store.Store.live_session_for_robot`.
"""

from __future__ import annotations

import math
from datetime import UTC, date, datetime, timedelta
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Query, Request, status
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BeforeValidator

from server.api.paging import DEFAULT_LIMIT, PAGED, Limit, Offset, set_page_headers
from server.api.schemas import (
    LOGIN_RESPONSES,
    NOT_FOUND,
    AmendmentCreate,
    Code,
    EventPublic,
    MarkCreate,
    Message,
    PhaseMark,
    PhasePublic,
    ProfilePublic,
    RobotId,
    RowId,
    SessionDetail,
    SessionPublic,
    SessionStart,
)
from server.deps import PatientReader, PatientWriter, SessionRunner, StoreDep
from server.http.contract import rfc3339
from sessions import exports
from sessions.errors import StoreInputError

router = APIRouter(prefix="/sessions", tags=["sessions"], responses=LOGIN_RESPONSES)
SessionId = RowId
CONFLICT = {409: {"model": Message}}
#: Largest JSON sample answer without decimation (rows).
MAX_JSON_ROWS = 200_000


@router.get("", response_model=list[SessionPublic], responses=PAGED)
def list_sessions(user: PatientReader, store: StoreDep, request: Request, response: Response,
                  subject_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
                  subject_code: Annotated[Code | None, Query(
                      description="the subject's code (as on the subject's page)")] = None,
                  status_: Annotated[Literal["live", "completed", "interrupted"] | None,
                                     Query(alias="status")] = None,
                  robot_id: RobotId | None = None,
                  since: Annotated[datetime, BeforeValidator(rfc3339)] | None = None,
                  until: Annotated[datetime, BeforeValidator(rfc3339)] | None = None,
                  on: Annotated[date | None, Query(
                      description="sessions started on this day (UTC), e.g. 2026-01-31; "
                                  "combines with since/until")] = None,
                  limit: Limit = DEFAULT_LIMIT, offset: Offset = 0) -> list[dict]:
    """Sessions, newest first; filter by subject (id or code), status, robot, start day and
    start date range. ``X-Total-Count`` and ``Link`` (next, prev) page the rest."""
    if on is not None:
        day = datetime(on.year, on.month, on.day, tzinfo=UTC)
        since = max(since, day) if since is not None else day
        end = day + timedelta(days=1) - timedelta(microseconds=1)
        until = min(until, end) if until is not None else end
    filters = {"subject_id": subject_id, "status": status_, "since": since, "until": until,
               "robot_id": robot_id, "subject_code": subject_code}
    out = store.list_sessions(**filters, limit=limit, offset=offset)
    set_page_headers(request, response, store.count_sessions(**filters), limit, offset)
    store.audit(user, "read", "sessions", {"count": len(out), "subject_id": subject_id,
                                           "subject_code": subject_code})
    return out


@router.post("", response_model=SessionPublic, status_code=status.HTTP_201_CREATED,
             responses={**NOT_FOUND, **CONFLICT})
def start_session(body: SessionStart, user: SessionRunner, store: StoreDep,
                  request: Request) -> dict:
    """Start a live session on a robot (409 if the robot already has one, or while the
    daily robot check runs on it: the robot moves on its own then)."""
    from server.api.check_runs import refuse_while_checking
    refuse_while_checking(request.app, body.robot_id)
    return store.start_session(body.subject_id, body.robot_id, body.estimator,
                               body.params.model_dump(exclude_unset=True),
                               body.profile_version, by=user)


@router.get("/{session_id}", response_model=SessionDetail, responses=NOT_FOUND)
def get_session(session_id: SessionId, user: PatientReader, store: StoreDep) -> dict:
    out = store.get_session(session_id)
    store.audit(user, "read", f"session:{session_id}", {"subject_id": out["subject_id"]})
    return out


@router.post("/{session_id}/stop", response_model=SessionDetail,
             responses={**NOT_FOUND, **CONFLICT})
def stop_session(session_id: SessionId, user: SessionRunner, store: StoreDep) -> dict:
    """Complete the session: its last phase ends, its metrics are computed."""
    return store.stop_session(session_id, by=user)


@router.post("/{session_id}/resume", response_model=SessionPublic,
             responses={**NOT_FOUND, **CONFLICT})
def resume_session(session_id: SessionId, user: SessionRunner, store: StoreDep) -> dict:
    """An interrupted session goes live again (409 if its robot has another live one)."""
    out = store.mark_resumed(session_id, by=user)
    store.audit(user, "resume", f"session:{session_id}")
    return out


@router.post("/{session_id}/phases", response_model=PhasePublic,
             status_code=status.HTTP_201_CREATED, responses={**NOT_FOUND, **CONFLICT})
def mark_phase(session_id: SessionId, body: PhaseMark, user: SessionRunner,
               store: StoreDep) -> dict:
    """Start a phase (mode, K_v, B_v) at sample time ``t_s``; the previous one ends there."""
    k_v, b_v = body.gains()
    return store.add_phase(session_id, body.mode, body.t_s, k_v, b_v, by=user)


@router.post("/{session_id}/marks", status_code=status.HTTP_201_CREATED,
             responses={**NOT_FOUND, **CONFLICT})
def add_mark(session_id: SessionId, body: MarkCreate, user: SessionRunner,
             store: StoreDep) -> dict:
    """A therapist's mark (or note, or alert) at sample time ``t_s``; 409 once the session
    is completed (a completed session is read-only)."""
    e = store.add_event(session_id, body.kind, body.t_s, {"label": body.label}, by=user)
    store.audit(user, "create", f"session:{session_id}",
                {"event": e["id"], "kind": body.kind, "t_s": e["t_s"]})
    return {**e, "created_at": e["created_at"].isoformat()}


@router.post("/{session_id}/amendments", response_model=EventPublic,
             status_code=status.HTTP_201_CREATED, responses={**NOT_FOUND, **CONFLICT})
def add_amendment(session_id: SessionId, body: AmendmentCreate, user: SessionRunner,
                  store: StoreDep) -> dict:
    """Amend a completed session: a separate record (kind ``amendment``, its author and
    time, in the audit log as ``amend``) beside the session's own, which is not changed.
    409 for a session that is not completed (it takes marks)."""
    return store.add_amendment(session_id, body.text, body.t_s, by=user)


@router.post("/{session_id}/identification/accept", response_model=ProfilePublic,
             status_code=status.HTTP_201_CREATED,
             responses={**NOT_FOUND, 409: {"model": Message,
                                           "description": "the session has no accepted "
                                                          "online fit (or no profile to "
                                                          "start from)"}})
def accept_online_fit(session_id: SessionId, user: PatientWriter, store: StoreDep) -> dict:
    """The session's accepted online fit (the worker's tracked K and B) as a new
    profile version of the subject on the session's robot: provenance "online, session N,
    phases ...", source ``identification:online``; audited. 409 when the session has no
    accepted fit (docs/identification.md)."""
    from sessions.identification import accept_online_fit as accept
    return accept(store, session_id, by=user)


#: Decimals of the JSON export's sample time: 0.1 us (the 2 kHz sample clock is exact
#: there; binary float noise such as 165.89950000000002 is not).
T_DECIMALS = 7
#: Columns that are flags: JSON booleans (null where unknown), 0/1 in the CSV.
BOOL_COLUMNS = ("held",)
#: The most rows a plot request (``purpose=plot``) gets (more asked: this many), and what
#: it gets when it names no ``max_points``: a few screens' width.
PLOT_MAX_POINTS = 20_000
PLOT_DEFAULT_POINTS = 2_000


def _jsonable(a: np.ndarray, decimals: int | None = None) -> list:
    """A column as JSON values: NaN as null; ``decimals`` rounds (the stored float32
    channels are written as stored: rounding would cut a small value's digits)."""
    if a.dtype.kind == "f":
        r = a.astype(float) if decimals is None else np.round(a.astype(float), decimals)
        return [None if not math.isfinite(x) else x for x in r.tolist()]
    return a.tolist()


def _flags(a: np.ndarray) -> list:
    return [None if not math.isfinite(x) else bool(x) for x in np.asarray(a, float).tolist()]


@router.get("/{session_id}/samples", responses={
    **NOT_FOUND, 200: {"content": {"text/csv": {}, "application/json": {}},
                       "description": "samples and estimates"}})
def get_samples(session_id: SessionId, user: PatientReader, store: StoreDep,
                format: Literal["csv", "json"] = "csv",
                t0: Annotated[float | None, Query(ge=-1e9, le=1e9, allow_inf_nan=False)] = None,
                t1: Annotated[float | None, Query(ge=-1e9, le=1e9, allow_inf_nan=False)] = None,
                max_points: Annotated[int | None, Query(ge=2, le=1_000_000)] = None,
                purpose: Annotated[Literal["export", "plot"], Query(
                    description="``plot``: the review page drawing what is on screen, "
                                "not an export: no audit row, decimated to ``max_points`` "
                                "(default 2000, at most 20000); ``export`` (default): "
                                "audited")] = "export"
                ) -> Response:
    """Samples and estimates in ``[t0, t1]`` (sample time, s) as recording CSV or JSON
    (``t1 < t0``: 422).

    ``max_points`` decimates: each bucket keeps every channel's min and max, so spikes
    survive. JSON without ``max_points`` is limited to 200000 rows (100 s at 2 kHz): pass
    ``max_points``, narrow ``t0``/``t1`` or page through the session with them. In JSON the
    sample time is rounded to 0.1 us and ``held`` is a boolean (null: unknown); a
    ``max_points`` above 200000 decimates to 200000 (``decimated`` says so)."""
    if t0 is not None and t1 is not None and t1 < t0:
        raise StoreInputError(f"t1 ({t1!r}) is before t0 ({t0!r})", field="t1")
    if purpose == "plot":
        # a screen's worth at most: the unaudited drawing is never a way round the export
        max_points = min(max_points or PLOT_DEFAULT_POINTS, PLOT_MAX_POINTS)
    info = store.session_info(session_id)
    if purpose == "export":
        # what a person asked for; the page's own drawing (purpose=plot) is not an export
        store.audit(user, "export", f"session:{session_id}",
                    {"subject_id": info["subject_id"], "format": format, "t0": t0, "t1": t1,
                     "max_points": max_points})
    if format == "csv" and max_points is None:
        return StreamingResponse(
            exports.iter_csv(store.iter_samples(session_id, t0, t1)), media_type="text/csv",
            headers={"Content-Disposition":
                     f'attachment; filename="session-{session_id}.csv"'})
    if max_points is not None:
        # every max_points the schema allows is served: JSON's row limit caps it
        points = min(max_points, MAX_JSON_ROWS) if format == "json" else max_points
        data = store.decimated_samples(session_id, points, t0, t1)
        decimated = bool(data.pop("decimated"))
    else:
        data = store.read_samples(session_id, t0, t1)
        decimated = False
    if format == "csv":
        return Response(b"".join(exports.iter_csv([data])), media_type="text/csv")
    n = int(data["t_s"].size)
    if n > MAX_JSON_ROWS:
        raise StoreInputError(f"{n} rows is too many for JSON: pass max_points, narrow "
                              f"t0/t1 or use format=csv", field="max_points")
    columns = {}
    for c in exports.CSV_COLUMNS:
        if c == "phase":
            continue
        a = np.asarray(data[c])
        columns[c] = (_flags(a) if c in BOOL_COLUMNS else
                      _jsonable(a, T_DECIMALS if c == "t_s" else None))
    columns["phase"] = [str(p) for p in data["phase"]]
    return JSONResponse({"session_id": session_id, "n": n, "decimated": decimated,
                         "columns": columns})
