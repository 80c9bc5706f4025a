"""Request and response schemas, one family per entity (``SubjectCreate``, ``SubjectPublic``...).

Request models forbid unknown fields and non-finite numbers, so a typo or a NaN is a
422 naming the field, before anything is stored.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import Path
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StringConstraints,
    create_model,
    model_validator,
)

from sessions.ids import MODE_PATTERN, ROBOT_ID_PATTERN, anchored
from sessions.store import BODY_MASS_KG, FOOT_LENGTH_M

Code = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
RobotId = Annotated[str, StringConstraints(pattern=anchored(ROBOT_ID_PATTERN))]
Mode = Annotated[str, StringConstraints(pattern=anchored(MODE_PATTERN))]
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


def _json_integer(value: Any) -> Any:
    """JSON Schema's ``integer`` is a number with no fraction: ``3.0`` is one, ``"3"`` not."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def body_int(**constraints: Any) -> Any:
    """An integer field of a request body (strict, but ``3.0`` counts, as in JSON Schema)."""
    return Annotated[int, Field(**constraints), BeforeValidator(_json_integer)]


class In(BaseModel):
    # strict: ``false`` is not a number and ``"1"`` is not an integer (the schema's types)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


def _drop_default(schema: dict[str, Any]) -> None:
    schema.pop("default", None)


def optional(**constraints: Any) -> Any:
    """An optional body field that may be left out but not sent as ``null`` (the schema
    says neither ``null`` nor a default)."""
    return Field(None, json_schema_extra=_drop_default, **constraints)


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

def _password_schema(schema: dict[str, Any]) -> None:
    from server.auth.passwords import schema_constraints
    schema.update(schema_constraints())


#: A new password (server.auth.passwords: NIST SP 800-63B; the common list is in the schema).
Password = Annotated[str, Field(min_length=8, max_length=256,
                                json_schema_extra=_password_schema)]


class UserCreate(In):
    username: Code
    password: Password
    role: Role


class Logout(In):
    token: Annotated[str, Field(min_length=1, max_length=4096,
                                description="the access token to revoke")]


class PasswordChange(In):
    current_password: Annotated[str, Field(min_length=1, max_length=256)]
    new_password: Password


class UserRoleUpdate(In):
    role: Role


class PasswordReset(In):
    password: Password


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
    code: Code = optional()
    body_mass_kg: BodyMass = optional()
    foot_length_m: FootLength = optional()
    affected_side: Side = optional()
    notes: Annotated[str, Field(max_length=4000)] = optional()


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

def _limit(path: str) -> float:
    from estimation.profile import _LIMITS
    return _LIMITS[path]


class GravityIn(In):
    mass_kg: Annotated[float, Field(ge=0, le=_limit("gravity.mass_kg"))]
    com_distance_m: Annotated[float, Field(ge=-_limit("gravity.com_distance_m"),
                                           le=_limit("gravity.com_distance_m"))]


class FrictionIn(In):
    static_nm: Annotated[float, Field(ge=0, le=_limit("friction.static_nm"))]
    coulomb_nm: Annotated[float, Field(ge=0, le=_limit("friction.coulomb_nm"))]
    viscous_nm_s_per_rad: Annotated[float, Field(ge=0,
                                                 le=_limit("friction.viscous_nm_s_per_rad"))]
    stick_velocity_rad_s: Annotated[float, Field(gt=0,
                                                 le=_limit("friction.stick_velocity_rad_s"))]


class ProfileIn(In):
    """The profile JSON contract (docs/design.md), as :meth:`estimation.profile.Profile.
    from_dict` checks it; unknown top-level fields are kept (``extra``)."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False, strict=True)
    inertia_kg_m2: Annotated[float, Field(gt=0, le=_limit("inertia_kg_m2"))]
    damping_nm_s_per_rad: Annotated[float, Field(ge=0, le=_limit("damping_nm_s_per_rad"))]
    stiffness_nm_per_rad: Annotated[float, Field(ge=0, le=_limit("stiffness_nm_per_rad"))] = \
        optional()
    gravity: GravityIn
    friction: FrictionIn
    provenance: dict[str, Any] = optional()


class ProfileCreate(In):
    robot_id: RobotId
    profile: ProfileIn = Field(description="the profile JSON (docs/design.md contract)")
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



# -- identification jobs -----------------------------------------------------------------------

IdentifyKind = Literal["impedance", "friction"]
#: ``method`` of an impedance upload (sessions.identification.IMPEDANCE_METHODS).
IdentifyMethod = Literal["auto", "time-domain", "joint", "frequency", "plain"]
JobState = Literal["queued", "running", "done", "failed"]


class IdentificationJobPublic(Out):
    """An identification from an upload, run in the background (server/jobs/identify_jobs.py)."""

    id: int
    subject_id: int
    robot_id: str
    kind: IdentifyKind
    method: IdentifyMethod
    kv_nm_per_rad: float
    bv_nm_s_per_rad: float
    filename: str
    upload_bytes: int
    state: JobState = Field(description="queued, running, then done or failed")
    progress: float = Field(ge=0, le=1, description="0 to 1, by stage: decoding, fitting, "
                                                    "storing")
    message: str = Field(description="the current stage, in words")
    profile: ProfilePublic | None = Field(description="the new profile version (done)")
    error: str | None = Field(description="why it failed (failed): what a synchronous call "
                                          "would have answered as a 422")
    created_by: int | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


#: The headers of the identify route's answers, as the OpenAPI document gives them.
LOCATION_HEADER = {"Location": {"description": "the job: /api/v1/identification-jobs/{id}",
                                "required": True, "schema": {"type": "string"}}}
RETRY_AFTER_HEADER = {"Retry-After": {"description": "seconds to wait before trying again",
                                      "required": True,
                                      "schema": {"type": "integer", "minimum": 1}}}

# -- sessions --------------------------------------------------------------------------------

def _param_type(spec: Any) -> Any:
    """The JSON Schema of one estimator parameter: its range (``ParamSpec.check``)."""
    if spec.choices is not None:
        values = sorted(set(spec.choices.values()))
        return Annotated[float, Field(ge=values[0], le=values[-1], multiple_of=1,
                                      description=spec.doc)]
    lo = max(spec.minimum, -1e9)
    hi = min(spec.maximum, 1e9)
    if spec.strictly_positive and lo <= 0:
        return Annotated[float, Field(gt=0, le=hi, description=spec.doc)]
    return Annotated[float, Field(ge=lo, le=hi, description=spec.doc)]


def _session_start(estimator: str) -> type[In]:
    from estimation.estimators import param_specs
    from sessions.store import WORKER_PARAMS
    fields: dict[str, Any] = {k: (_param_type(v), optional())
                              for k, v in param_specs(estimator).items()}
    for k in WORKER_PARAMS:
        fields[k] = (Annotated[float, Field(gt=0, le=1000, description="N m")], optional())
    title = "".join(p.capitalize() for p in estimator.split("-"))
    params = create_model(f"{title}Params", __base__=In, **fields)
    return create_model(
        f"SessionStart{title}", __base__=In,
        robot_id=(RobotId, ...),
        subject_id=(body_int(ge=1, le=2**31 - 1), ...),
        estimator=(Literal[estimator], ...),
        params=(params, Field(default_factory=params)),
        profile_version=(body_int(ge=1, le=2**31 - 1), optional(
            description="the subject's profile version on this robot (default: latest)")))


def _session_start_union() -> Any:
    from typing import Union

    from estimation.estimators import ESTIMATOR_NAMES
    models = tuple(_session_start(n) for n in ESTIMATOR_NAMES)
    return Annotated[Union[models], Field(discriminator="estimator")]  # noqa: UP007


#: Start a session: one body model per estimator, each with that estimator's parameters.
SessionStart = _session_start_union()


class PhaseMark(In):
    """A phase's mode and gains. The gains go by their unit-suffixed names, as in the
    robot's commands and controller state (``k_v_nm_per_rad``, ``b_v_nm_s_per_rad``);
    the short ``k_v``, ``b_v`` of older clients are still read (not both at once)."""

    model_config = ConfigDict(json_schema_extra={"allOf": [
        {"not": {"required": ["k_v", "k_v_nm_per_rad"]}},
        {"not": {"required": ["b_v", "b_v_nm_s_per_rad"]}}]})
    mode: Mode = Field(description="passive, active-1, active-2, active-3, ...")
    k_v_nm_per_rad: Impedance = optional(description="impedance stiffness K_v, N m/rad")
    b_v_nm_s_per_rad: Impedance = optional(description="impedance damping B_v, N m s/rad")
    k_v: Impedance = optional(description="K_v, N m/rad: the older name of k_v_nm_per_rad")
    b_v: Impedance = optional(description="B_v, N m s/rad: the older name of "
                                          "b_v_nm_s_per_rad")
    t_s: SampleTime = optional(description="start (sample time); default: now")

    @model_validator(mode="after")
    def _one_name(self) -> PhaseMark:
        for new, old in (("k_v_nm_per_rad", "k_v"), ("b_v_nm_s_per_rad", "b_v")):
            if new in self.model_fields_set and old in self.model_fields_set:
                raise ValueError(f"give {new} or {old}, not both")
        return self

    def gains(self) -> tuple[float | None, float | None]:
        """``(K_v, B_v)`` whichever name carried them."""
        k = self.k_v_nm_per_rad if self.k_v_nm_per_rad is not None else self.k_v
        b = self.b_v_nm_s_per_rad if self.b_v_nm_s_per_rad is not None else self.b_v
        return k, b


class AmendmentCreate(In):
    """An amendment to a completed session: what is corrected or added, and where."""
    text: Annotated[str, Field(min_length=1, max_length=2000, pattern=r"\S",
                               description="the amendment (what is corrected or added)")]
    t_s: SampleTime = optional(description="the sample time it is about, if any")


class MarkCreate(In):
    t_s: SampleTime = optional()
    label: Annotated[str, Field(max_length=200)] = ""
    kind: Literal["mark", "alert", "note"] = "mark"


class PhasePublic(Out):
    id: int
    index: int
    mode: str
    k_v_nm_per_rad: float | None = Field(None, description="K_v, N m/rad")
    b_v_nm_s_per_rad: float | None = Field(None, description="B_v, N m s/rad")
    k_v: float | None = Field(description="K_v, N m/rad (the older name, kept for clients)")
    b_v: float | None = Field(description="B_v, N m s/rad (the older name)")
    t_start_s: float
    t_end_s: float | None

    @model_validator(mode="after")
    def _unit_names(self) -> PhasePublic:
        self.k_v_nm_per_rad = self.k_v
        self.b_v_nm_s_per_rad = self.b_v
        return self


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
