"""Identification jobs (``POST /subjects/{id}/profiles/identify`` makes them): their state,
progress and result, readable by whoever may read the subject's profiles."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.schemas import LOGIN_RESPONSES, NOT_FOUND, IdentificationJobPublic, RowId
from server.deps import PatientReader, StoreDep

router = APIRouter(prefix="/identification-jobs", tags=["subjects"], responses=LOGIN_RESPONSES)


@router.get("/{job_id}", response_model=IdentificationJobPublic, responses=NOT_FOUND)
def get_identification_job(job_id: RowId, user: PatientReader, store: StoreDep) -> dict:
    """The job: ``state`` (queued, running, done, failed), ``progress`` (0 to 1) and
    ``message`` (the stage), then ``profile`` (the new version) or ``error`` (why not).

    A job whose API process stopped before it finished reads as ``failed``
    ("interrupted: ..."). 404 for a job that does not exist. A read of a finished job (its
    profile or error) is audited; the polls while it runs are not (one row each would say
    nothing about the subject)."""
    out = store.get_identification_job(job_id)
    if out["state"] in ("done", "failed"):
        store.audit(user, "read", f"subject:{out['subject_id']}",
                    {"identification_job": job_id, "state": out["state"]})
    return out
