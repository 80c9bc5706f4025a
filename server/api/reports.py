"""Reports for a clinician's file: a session's PDF and a subject's progress PDF.

``GET /sessions/{id}/report?format=pdf`` and ``GET /subjects/{id}/report?format=pdf``
(admin, therapist, clinician: ``patient:read``; every download is in the audit log as
an ``export``). The FHIR export is ``GET /subjects/{id}/progress?format=fhir`` beside the
JSON and CSV progress (:mod:`server.api.subjects`). Rendering takes a second or more:
the routes are plain functions, so FastAPI runs them off the event loop, at most
``report_workers`` at once per process (more: 429 with ``Retry-After``), and the PDFs of
completed sessions are cached (:mod:`server.jobs.report_cache`).
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from fastapi.responses import Response

from server.api.schemas import LOGIN_RESPONSES, NOT_FOUND, RETRY_AFTER_HEADER, Message, RowId
from server.deps import PatientReader, SettingsDep, StoreDep
from server.jobs.report_cache import fingerprint, report_gate
from sessions.reports import build
from sessions.reports.progress_pdf import render_progress_report
from sessions.reports.session_pdf import render_session_report

router = APIRouter(tags=["reports"], responses=LOGIN_RESPONSES)
PDF = {200: {"content": {"application/pdf": {}}, "description": "the report (PDF)"},
       429: {"model": Message, "headers": RETRY_AFTER_HEADER,
             "description": "every report slot of this server is rendering: retry after "
                            "`Retry-After` seconds"}}


def _pdf(data: bytes, filename: str) -> Response:
    return Response(data, media_type="application/pdf",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"',
                             "Cache-Control": "no-store"})


@router.get("/sessions/{session_id}/report", response_class=Response,
            responses={**NOT_FOUND, **PDF})
def session_report(session_id: RowId, user: PatientReader, store: StoreDep,
                   settings: SettingsDep, request: Request,
                   format: Literal["pdf"] = "pdf") -> Response:
    """The session report: subject code, session, date, robot, estimator and profile
    version; the phases (mode, K_v, B_v, duration) with their dynamometry and error
    metrics and uncertainties; plots of the angle, the robot and ankle torque with its
    band, the passive/active split and the torque-angle curves; observability notes."""
    info = store.session_info(session_id)
    subject = store.get_subject(info["subject_id"])
    key = (("session", session_id, fingerprint(info, subject))
           if info["status"] == "completed" else None)
    pdf = report_gate(request.app, settings).get(
        key, lambda: render_session_report(build.session_report_data(store, session_id)))
    store.audit(user, "export", f"session:{session_id}",
                {"report": format, "subject_id": info["subject_id"]})
    return _pdf(pdf, f"talus-session-{session_id}.pdf")


@router.get("/subjects/{subject_id}/report", response_class=Response,
            responses={**NOT_FOUND, **PDF})
def progress_report(subject_id: RowId, user: PatientReader, store: StoreDep,
                    settings: SettingsDep, request: Request,
                    format: Literal["pdf"] = "pdf") -> Response:
    """The progress report: the subject's metrics across sessions, their change from the
    first session and trend plots."""
    subject = store.get_subject(subject_id)
    sessions = store.list_sessions(subject_id=subject_id, limit=100_000)
    done = all(x["status"] == "completed" for x in sessions)
    key = ("progress", subject_id, fingerprint(subject, sessions)) if done else None
    pdf = report_gate(request.app, settings).get(
        key, lambda: render_progress_report(build.progress_data(store, subject_id)))
    store.audit(user, "export", f"subject:{subject_id}", {"report": format})
    return _pdf(pdf, f"talus-subject-{subject_id}-progress.pdf")
