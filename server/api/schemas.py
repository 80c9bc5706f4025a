"""Request and response schemas, one family per entity (``SubjectCreate``, ``SubjectPublic``...).

Request models forbid unknown fields and non-finite numbers, so a typo or a NaN is a
422 naming the field, before anything is stored.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import Path
from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from sessions.store import BODY_MASS_KG, FOOT_LENGTH_M

Code = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
RobotId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
Mode = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_-]{0,31}$")]
EstimatorName = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_-]{0,63}$")]
ParamName = Annotated[str, StringConstraints(pattern=r"^[A-Za-z_][A-Za-z0-9_.]{0,63}$")]
Side = Literal["left", "right", "both", "none"]
Role = Literal["admin", "therapist", "clinician"]
BodyMass = Annotated[float, Field(gt=BODY_MASS_KG[0], lt=BODY_MASS_KG[1],
                                  description="body mass in kg, in (2, 400)")]
FootLength = Annotated[float, Field(gt=FOOT_LENGTH_M[0], lt=FOOT_LENGTH_M[1],
                                    description="foot length in m, in (0.1, 0.4)")]
SampleTime = Annotated[float, Field(ge=-1e9, le=1e9, description="sample time, s")]
Impedance = Annotated[float, Field(ge=0, le=10000)]
#: A stored row's id in a path (``/subjects/{subject_id}``): the store's key range.
RowId = Annotated[int, Path(ge=1, le=2**31 - 1)]


class In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class Message(Out):
    detail: str


#: The error answers of every route behind the login (a router's ``responses``).
LOGIN_RESPONSES = {401: {"model": Message}, 403: {"model": Message}}
#: The error answer of a route that names a stored row.
NOT_FOUND = {404: {"model": Message}}


class Health(Out):
    status: Literal["ok"]
    version: str
    store: str


class Token(Out):
    access_token: str
    token_type: Literal["bearer"]
    expires_in: int


# -- users ---------------------------------------------------------------------------------

class UserCreate(In):
    username: Code
    password: Annotated[str, Field(min_length=8, max_length=256)]
    role: Role


class UserPublic(Out):
    id: int
    username: str
    role: Role
    disabled: bool
    created_at: datetime


# -- subjects --------------------------------------------------------------------------------

class SubjectCreate(In):
    code: Code = Field(description="pseudonymous code, unique; never a name")
    body_mass_kg: BodyMass
    foot_length_m: FootLength
    affected_side: Side
    notes: Annotated[str, Field(max_length=4000)] = ""


class SubjectUpdate(In):
    code: Code | None = None
    body_mass_kg: BodyMass | None = None
    foot_length_m: FootLength | None = None
    affected_side: Side | None = None
    notes: Annotated[str, Field(max_length=4000)] | None = None


class SubjectPublic(Out):
    id: int
    code: str
    body_mass_kg: float
    foot_length_m: float
    affected_side: Side
    notes: str
    created_at: datetime
    updated_at: datetime


# -- profiles --------------------------------------------------------------------------------

class ProfileCreate(In):
    robot_id: RobotId
    profile: dict[str, Any] = Field(description="the profile JSON (DESIGN.md contract)")
    fit_quality: dict[str, Any] | None = None
    recording: dict[str, Any] | None = Field(
        None, description="provenance: the identification recording (name, sha256, ...)")


class ProfilePublic(Out):
    id: int
    subject_id: int
    robot_id: str
    version: int
    profile: dict[str, Any]
    source: str
    recording: dict[str, Any] | None
    fit_quality: dict[str, Any] | None
    created_by: int | None
    created_at: datetime


# -- sessions --------------------------------------------------------------------------------

class SessionStart(In):
    robot_id: RobotId
    subject_id: Annotated[int, Field(ge=1, le=2**31 - 1)]
    estimator: EstimatorName
    params: dict[ParamName, Annotated[float, Field(ge=-1e9, le=1e9)]] = Field(
        default_factory=dict, max_length=64)
    profile_version: Annotated[int, Field(ge=1, le=2**31 - 1)] | None = Field(
        None, description="the subject's profile version on this robot (default: latest)")


class PhaseMark(In):
    mode: Mode = Field(description="passive, active-1, active-2, active-3, ...")
    k_v: Impedance | None = Field(None, description="impedance stiffness K_v, N m/rad")
    b_v: Impedance | None = Field(None, description="impedance damping B_v, N m s/rad")
    t_s: SampleTime | None = Field(None, description="start (sample time); default: now")


class MarkCreate(In):
    t_s: SampleTime | None = None
    label: Annotated[str, Field(max_length=200)] = ""
    kind: Literal["mark", "alert", "note"] = "mark"


class PhasePublic(Out):
    id: int
    index: int
    mode: str
    k_v: float | None
    b_v: float | None
    t_start_s: float
    t_end_s: float | None


class EventPublic(Out):
    id: int
    kind: str
    t_s: float | None
    payload: dict[str, Any]
    created_at: datetime
    created_by: int | None


class SessionPublic(Out):
    id: int
    subject_id: int
    robot_id: str
    estimator: str
    params: dict[str, Any]
    profile_id: int | None
    profile_version: int | None
    status: Literal["live", "completed", "interrupted"]
    started_at: datetime
    ended_at: datetime | None
    first_sample_t_s: float | None
    last_sample_t_s: float | None
    n_samples: int


class SessionDetail(SessionPublic):
    profile: dict[str, Any] | None
    phases: list[PhasePublic]
    events: list[EventPublic]
    metrics: list[dict[str, Any]]


class RobotPublic(Out):
    id: str
    name: str
    created_at: datetime


class AuditPublic(Out):
    id: int
    at: datetime
    user_id: int | None
    username: str
    action: str
    target: str
    detail: dict[str, Any]
