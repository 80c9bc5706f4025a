"""Subjects, their parameter profiles (versioned per robot) and their progress."""

from __future__ import annotations

import json
import math
from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, HTTPException, Query, Request, UploadFile, status
from fastapi.responses import Response

from server.api.paging import DEFAULT_LIMIT, PAGED, Limit, Offset, page_of, set_page_headers
from server.api.schemas import (
    LOCATION_HEADER,
    LOGIN_RESPONSES,
    NOT_FOUND,
    RETRY_AFTER_HEADER,
    Code,
    IdentificationJobPublic,
    IdentifyKind,
    IdentifyMethod,
    Message,
    ProfileCreate,
    ProfilePublic,
    RobotId,
    RowId,
    SubjectCreate,
    SubjectPublic,
    SubjectUpdate,
)
from server.deps import PatientReader, PatientWriter, SettingsDep, StoreDep
from sessions import exports
from sessions.errors import LimitReached, StoreInputError

router = APIRouter(prefix="/subjects", tags=["subjects"], responses=LOGIN_RESPONSES)
SubjectId = RowId


@router.get("", response_model=list[SubjectPublic], responses=PAGED)
def list_subjects(user: PatientReader, store: StoreDep, request: Request, response: Response,
                  code: Annotated[Code | None, Query(description="only the subject with this "
                                                                 "code")] = None,
                  limit: Limit = DEFAULT_LIMIT, offset: Offset = 0) -> list[dict]:
    """Subjects by id; ``X-Total-Count`` and ``Link`` (next, prev) page the rest."""
    out = store.list_subjects(limit, offset, code=code)
    set_page_headers(request, response, store.count_subjects(code=code), limit, offset)
    store.audit(user, "read", "subjects", {"count": len(out)})
    return out


@router.post("", response_model=SubjectPublic, status_code=status.HTTP_201_CREATED,
             responses={409: {"model": Message}})
def create_subject(body: SubjectCreate, user: PatientWriter, store: StoreDep) -> dict:
    return store.create_subject(body.model_dump(), by=user)


@router.get("/{subject_id}", response_model=SubjectPublic, responses=NOT_FOUND)
def get_subject(subject_id: SubjectId, user: PatientReader, store: StoreDep) -> dict:
    out = store.get_subject(subject_id)
    store.audit(user, "read", f"subject:{subject_id}")
    return out


@router.patch("/{subject_id}", response_model=SubjectPublic,
              responses={**NOT_FOUND, 409: {"model": Message}})
def update_subject(subject_id: SubjectId, body: SubjectUpdate, user: PatientWriter,
                   store: StoreDep) -> dict:
    changes = body.model_dump(exclude_unset=True)  # null is refused by the schema
    return store.update_subject(subject_id, changes, by=user)


@router.get("/{subject_id}/profiles", response_model=list[ProfilePublic],
            responses={**NOT_FOUND, **PAGED})
def list_profiles(subject_id: SubjectId, user: PatientReader, store: StoreDep,
                  request: Request, response: Response, robot_id: RobotId | None = None,
                  limit: Limit = DEFAULT_LIMIT, offset: Offset = 0) -> list[dict]:
    """Every profile version of the subject (optionally on one robot), oldest first."""
    out = page_of(request, response, store.list_profiles(subject_id, robot_id), limit, offset)
    store.audit(user, "read", f"subject:{subject_id}", {"profiles": len(out)})
    return out


@router.get("/{subject_id}/profiles/{robot_id}", response_model=ProfilePublic,
            responses=NOT_FOUND)
def latest_profile(subject_id: SubjectId, robot_id: RobotId, user: PatientReader,
                   store: StoreDep) -> dict:
    """The latest profile version of the subject on a robot."""
    out = store.get_profile(subject_id, robot_id)
    store.audit(user, "read", f"subject:{subject_id}", {"profile": out["id"]})
    return out


@router.get("/{subject_id}/profiles/{robot_id}/versions", response_model=list[ProfilePublic],
            responses={**NOT_FOUND, **PAGED})
def profile_versions(subject_id: SubjectId, robot_id: RobotId, user: PatientReader,
                     store: StoreDep, request: Request, response: Response,
                     limit: Limit = DEFAULT_LIMIT, offset: Offset = 0) -> list[dict]:
    out = page_of(request, response, store.list_profiles(subject_id, robot_id), limit, offset)
    store.audit(user, "read", f"subject:{subject_id}", {"profiles": len(out)})
    return out


@router.get("/{subject_id}/profiles/{robot_id}/versions/{version}",
            response_model=ProfilePublic, responses=NOT_FOUND)
def profile_version(subject_id: SubjectId, robot_id: RobotId,
                    version: RowId, user: PatientReader,
                    store: StoreDep) -> dict:
    out = store.get_profile(subject_id, robot_id, version)
    store.audit(user, "read", f"subject:{subject_id}", {"profile": out["id"]})
    return out


@router.post("/{subject_id}/profiles", response_model=ProfilePublic,
             status_code=status.HTTP_201_CREATED, responses=NOT_FOUND)
def create_profile(subject_id: SubjectId, body: ProfileCreate, user: PatientWriter,
                   store: StoreDep) -> dict:
    """A new profile version from a JSON body (validated like ``--profile`` files)."""
    return store.add_profile(subject_id, body.robot_id,
                             body.profile.model_dump(exclude_unset=True), source="manual",
                             recording=body.recording, fit_quality=body.fit_quality, by=user)


@router.post("/{subject_id}/profiles/identify", response_model=IdentificationJobPublic,
             status_code=status.HTTP_202_ACCEPTED, responses={
                 **NOT_FOUND,
                 202: {"description": "the job, queued: follow `Location` (GET "
                                      "/api/v1/identification-jobs/{job_id}) to its end",
                       "headers": LOCATION_HEADER, "links": {"GetIdentificationJob": {
                           "operationRef": "#/paths/~1api~1v1~1identification-jobs~1{job_id}"
                                           "/get",
                           "parameters": {"job_id": "$response.body#/id"}}}},
                 429: {"model": Message, "headers": RETRY_AFTER_HEADER,
                       "description": "too many identification jobs queued or running "
                                      "(per user, or held by this server): retry after "
                                      "`Retry-After` seconds"}})
def identify_profile(subject_id: SubjectId, user: PatientWriter, store: StoreDep,
                     settings: SettingsDep, request: Request, response: Response,
                     file: Annotated[UploadFile, File(description="recording CSV (.csv or "
                                                                  ".csv.gz)")],
                     robot_id: Annotated[RobotId, Form()],
                     kind: Annotated[IdentifyKind, Form()] = "impedance",
                     kv_nm_per_rad: Annotated[float, Form(ge=0, le=10000)] = 0.0,
                     bv_nm_s_per_rad: Annotated[float, Form(ge=0, le=10000)] = 0.0,
                     method: Annotated[IdentifyMethod, Form()] = "auto") -> dict:
    """Identify a new profile version from an uploaded recording (thesis chapter 3), as a
    background job: the answer is ``202`` with the job and its ``Location``; the job ends
    ``done`` with the new profile version, or ``failed`` with ``error`` saying why (a file
    that is not a recording CSV, a run that barely moves and the perturbation that would
    do, a method the base profile cannot serve).

    Checked here: the form fields, the upload's size and (gzip) inflated size and ratio
    (422 naming ``file``), the subject (404), the job limits (429 with ``Retry-After``).

    ``method`` (impedance): ``auto`` takes the base profile's friction out (the
    friction-aware fit, its Coulomb level checked against the recording)
    whenever that profile holds friction, else the plain fit; ``plain`` is eq. 3.14 as if
    the robot had no friction (the old fit, for comparison); ``time-domain``/``joint``/
    ``frequency`` pick the friction-aware fit's method and need a base profile with
    friction. ``fit_quality.warnings`` says when the recording disagrees with the base
    profile's friction.

    ``impedance``: inertia, damping, stiffness from a perturbation run under impedance
    control ``K_v``/``B_v`` (eq. 3.12-3.14); ``friction``: friction from a torque ramp
    (eq. 3.8-3.11). The rest of the profile comes from the subject's latest profile on
    that robot. The provenance records the recording (name, SHA-256) and the fit."""
    from sessions.inflate import OverLimit, check_limits
    from sessions.store.jobs import printable
    store.get_subject(subject_id)  # 404 before reading the upload
    raw = file.file.read()
    try:
        check_limits(raw, settings.max_inflated_bytes, settings.max_inflate_ratio)
    except OverLimit as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    try:
        job = request.app.state.identify_jobs.submit(
            subject_id, robot_id, raw, printable(file.filename or "upload.csv", 200),
            kind=kind, method=method,
            kv_nm_per_rad=kv_nm_per_rad, bv_nm_s_per_rad=bv_nm_s_per_rad, user=user)
    except LimitReached as exc:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, detail=str(exc),
                            headers={"Retry-After": str(max(1, math.ceil(exc.retry_after_s)))}
                            ) from None
    response.headers["Location"] = f"/api/v1/identification-jobs/{job['id']}"
    return job


@router.get("/{subject_id}/progress", responses={
    **NOT_FOUND, 200: {"content": {"application/json": {}, "text/csv": {},
                                   "application/fhir+json": {}},
                       "description": "one row per session and phase, or a FHIR R4 Bundle"}})
def progress(subject_id: SubjectId, user: PatientReader, store: StoreDep,
             format: Literal["json", "csv", "fhir"] = "json") -> Response:
    """One row per session and phase: date, mode, K_v, metrics, identified stiffness.

    ``format=fhir``: an HL7 FHIR R4 ``Bundle`` (``collection``) of the subject's
    Observations, one per session and metric, of a Patient that carries only the
    subject's code (docs/reports.md)."""
    if format == "fhir":
        from sessions.reports import build, fhir
        data = build.progress_data(store, subject_id)
        store.audit(user, "export", f"subject:{subject_id}", {"progress": format})
        from sessions.store import json_safe
        bundle = json_safe(fhir.progress_bundle(data["subject"], data["sessions"]))
        return Response(json.dumps(bundle, allow_nan=False),
                        media_type="application/fhir+json", headers={
                            "Content-Disposition":
                            f'attachment; filename="subject-{subject_id}-progress.fhir.json"'})
    rows = exports.progress_rows(store.progress(subject_id))
    store.audit(user, "export", f"subject:{subject_id}", {"progress": format})
    if format == "csv":
        return Response(exports.progress_csv(rows), media_type="text/csv",
                        headers={"Content-Disposition":
                                 f'attachment; filename="subject-{subject_id}-progress.csv"'})
    from fastapi.responses import JSONResponse

    from sessions.store import json_safe
    # a metric that is not a number (NaN, inf: a phase too short or too still to
    # measure) is null, as in the CSV's empty cell; JSON has no NaN (it was a 500)
    return JSONResponse(json_safe({"subject_id": subject_id,
                                   "columns": list(exports.PROGRESS_COLUMNS),
                                   "rows": [{k: r.get(k) for k in exports.PROGRESS_COLUMNS}
                                            for r in rows]}))
