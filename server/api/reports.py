"""Reports for a clinician's file: a session's PDF and a subject's progress PDF.

``GET /sessions/{id}/report?format=pdf`` and ``GET /subjects/{id}/report?format=pdf``
(admin, therapist, clinician: ``patient:read``; every download is in the audit log as
an ``export``). The FHIR export is ``GET /subjects/{id}/progress?format=fhir`` beside the
JSON and CSV progress (:mod:`server.api.subjects`). Rendering takes a second or more:
the routes are plain functions, so FastAPI runs them off the event loop.
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter
from fastapi.responses import Response

from server.api.schemas import LOGIN_RESPONSES, NOT_FOUND, RowId
from server.deps import PatientReader, StoreDep
from sessions.reports import build
from sessions.reports.progress_pdf import render_progress_report
from sessions.reports.session_pdf import render_session_report

router = APIRouter(tags=["reports"], responses=LOGIN_RESPONSES)
PDF = {200: {"content": {"application/pdf": {}}, "description": "the report (PDF)"}}


def _pdf(data: bytes, filename: str) -> Response:
    return Response(data, media_type="application/pdf",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"',
                             "Cache-Control": "no-store"})


@router.get("/sessions/{session_id}/report", response_class=Response,
            responses={**NOT_FOUND, **PDF})
def session_report(session_id: RowId, user: PatientReader, store: StoreDep,
                   format: Literal["pdf"] = "pdf") -> Response:
    """The session report: subject code, session, date, robot, estimator and profile
    version; the phases (mode, K_v, B_v, duration) with their dynamometry and error
    metrics and uncertainties; plots of the angle, the robot and ankle torque with its
    band, the passive/active split and the torque-angle curves; observability notes."""
    data = build.session_report_data(store, session_id)
    store.audit(user, "export", f"session:{session_id}",
                {"report": format, "subject_id": data["session"]["subject_id"]})
    return _pdf(render_session_report(data), f"talus-session-{session_id}.pdf")


@router.get("/subjects/{subject_id}/report", response_class=Response,
            responses={**NOT_FOUND, **PDF})
def progress_report(subject_id: RowId, user: PatientReader, store: StoreDep,
                    format: Literal["pdf"] = "pdf") -> Response:
    """The progress report: the subject's metrics across sessions, their change from the
    first session and trend plots."""
    data = build.progress_data(store, subject_id)
    store.audit(user, "export", f"subject:{subject_id}", {"report": format})
    return _pdf(render_progress_report(data), f"talus-subject-{subject_id}-progress.pdf")
