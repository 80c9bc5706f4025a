"""The store's tables (SQLAlchemy 2 declarative). The schema itself is made by the
alembic migrations in ``sessions/migrations``; a test checks the two agree.

Times of day are UTC (``UTCDateTime``); sample times (``*_t_s``) are the robot's
clock in seconds, as in the recording CSV.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

ROLES = ("admin", "therapist", "clinician")
SIDES = ("left", "right", "both", "none")
STATUSES = ("live", "completed", "interrupted")

#: Integer primary keys that may grow past 2**31 (chunks, events, audit rows).
BigId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


class UTCDateTime(sa.TypeDecorator):
    """A timezone-aware UTC datetime on every backend (SQLite keeps naive text)."""

    impl = sa.DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    type_annotation_map = {datetime: UTCDateTime, dict[str, Any]: sa.JSON}


class User(Base):
    __tablename__ = "users"
    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(sa.String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(sa.String(255))
    role: Mapped[str] = mapped_column(sa.String(16))
    disabled: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: Tokens carry the version they were issued under; logout, disabling the account and
    #: a password change increase it, so every older token stops working (migration 0003).
    token_version: Mapped[int] = mapped_column(sa.Integer, default=0, server_default="0")


class Subject(Base):
    """A pseudonymous subject: a code, anthropometrics, the affected side. No names."""

    __tablename__ = "subjects"
    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(sa.String(64), unique=True)
    body_mass_kg: Mapped[float] = mapped_column(sa.Float)
    foot_length_m: Mapped[float] = mapped_column(sa.Float)
    affected_side: Mapped[str] = mapped_column(sa.String(8))
    notes: Mapped[str] = mapped_column(sa.Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)


class Robot(Base):
    __tablename__ = "robots"
    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(128), default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ProfileVersion(Base):
    """One version of a subject's parameter profile on one robot, with its provenance."""

    __tablename__ = "profiles"
    __table_args__ = (sa.UniqueConstraint("subject_id", "robot_id", "version",
                                          name="uq_profiles_subject_robot_version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    subject_id: Mapped[int] = mapped_column(sa.ForeignKey("subjects.id"), index=True)
    robot_id: Mapped[str] = mapped_column(sa.ForeignKey("robots.id"))
    version: Mapped[int] = mapped_column(sa.Integer)
    profile: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    source: Mapped[str] = mapped_column(sa.String(32))
    recording: Mapped[dict[str, Any] | None] = mapped_column(sa.JSON, nullable=True)
    fit_quality: Mapped[dict[str, Any] | None] = mapped_column(sa.JSON, nullable=True)
    created_by: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Session(Base):
    """A recording session of one subject on one robot (at most one live per robot)."""

    __tablename__ = "sessions"
    __table_args__ = (
        sa.Index("uq_sessions_live_robot", "robot_id", unique=True,
                 sqlite_where=sa.text("status = 'live'"),
                 postgresql_where=sa.text("status = 'live'")),
        sa.Index("ix_sessions_subject_started", "subject_id", "started_at"),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    subject_id: Mapped[int] = mapped_column(sa.ForeignKey("subjects.id"))
    robot_id: Mapped[str] = mapped_column(sa.ForeignKey("robots.id"))
    estimator: Mapped[str] = mapped_column(sa.String(64))
    params: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    profile_id: Mapped[int | None] = mapped_column(sa.ForeignKey("profiles.id"), nullable=True)
    status: Mapped[str] = mapped_column(sa.String(16))
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    ended_at: Mapped[datetime | None] = mapped_column(nullable=True)
    first_sample_t_s: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    last_sample_t_s: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    n_samples: Mapped[int] = mapped_column(sa.BigInteger, default=0)
    recorder_host: Mapped[str | None] = mapped_column(sa.String(255), nullable=True)
    recorder_pid: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    recorder_heartbeat_at: Mapped[datetime | None] = mapped_column(nullable=True)
    metrics_stale: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    created_by: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id"), nullable=True)


class Phase(Base):
    """A protocol phase inside a session (mode, impedance K_v/B_v, start/end sample time)."""

    __tablename__ = "phases"
    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(sa.ForeignKey("sessions.id"), index=True)
    index: Mapped[int] = mapped_column(sa.Integer)
    mode: Mapped[str] = mapped_column(sa.String(32))
    k_v: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    b_v: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    t_start_s: Mapped[float] = mapped_column(sa.Float)
    t_end_s: Mapped[float | None] = mapped_column(sa.Float, nullable=True)


class Event(Base):
    """Therapist's marks, alerts, interruptions: anything with a time inside a session."""

    __tablename__ = "events"
    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(sa.ForeignKey("sessions.id"), index=True)
    kind: Mapped[str] = mapped_column(sa.String(32))
    t_s: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    payload: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id"), nullable=True)


class Chunk(Base):
    """At most one second of samples and estimates, compressed (see sessions.chunks)."""

    __tablename__ = "chunks"
    __table_args__ = (sa.Index("ix_chunks_session_t0", "session_id", "t0_s"),)
    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(sa.ForeignKey("sessions.id"))
    seq0: Mapped[int] = mapped_column(sa.BigInteger)
    seq1: Mapped[int] = mapped_column(sa.BigInteger)
    n: Mapped[int] = mapped_column(sa.Integer)
    t0_s: Mapped[float] = mapped_column(sa.Float)
    t1_s: Mapped[float] = mapped_column(sa.Float)
    codec: Mapped[str] = mapped_column(sa.String(16))
    data: Mapped[bytes] = mapped_column(sa.LargeBinary)
    #: When the chunk was written: PostgreSQL's monthly partition key (sessions.partitions).
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Metric(Base):
    """Metrics of one phase (``phase_id``) or of the whole session (``phase_id`` NULL)."""

    __tablename__ = "metrics"
    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(sa.ForeignKey("sessions.id"), index=True)
    phase_id: Mapped[int | None] = mapped_column(sa.ForeignKey("phases.id"), nullable=True)
    label: Mapped[str] = mapped_column(sa.String(32))
    values: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    computed_at: Mapped[datetime] = mapped_column(default=utcnow)


class AuditEntry(Base):
    """Who read, exported or changed what (added by revision 0002)."""

    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    user_id: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    username: Mapped[str] = mapped_column(sa.String(64))
    action: Mapped[str] = mapped_column(sa.String(32))
    target: Mapped[str] = mapped_column(sa.String(128))
    detail: Mapped[dict[str, Any]] = mapped_column(sa.JSON)


class LoginFailure(Base):
    """Failed logins per key (``user:NAME`` or ``ip:ADDR``) for the backoff (revision 0002)."""

    __tablename__ = "login_failures"
    key: Mapped[str] = mapped_column(sa.String(200), primary_key=True)
    count: Mapped[int] = mapped_column(sa.Integer)
    last_at: Mapped[datetime] = mapped_column()
    locked_until: Mapped[datetime | None] = mapped_column(nullable=True)


class IdentificationJob(Base):
    """An identification from an uploaded recording, run in the background (revision 0005).

    ``runner_*`` name the API process whose executor holds the job (its upload is held in
    that process's memory only until the job runs); a job left ``queued`` or ``running`` by
    a process that is gone reads as ``failed`` (:mod:`sessions.store.jobs`)."""

    __tablename__ = "identification_jobs"
    __table_args__ = (sa.Index("ix_identification_jobs_user_state", "created_by", "state"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    subject_id: Mapped[int] = mapped_column(sa.ForeignKey("subjects.id"), index=True)
    robot_id: Mapped[str] = mapped_column(sa.String(64))
    kind: Mapped[str] = mapped_column(sa.String(16))
    method: Mapped[str] = mapped_column(sa.String(16))
    kv_nm_per_rad: Mapped[float] = mapped_column(sa.Float)
    bv_nm_s_per_rad: Mapped[float] = mapped_column(sa.Float)
    filename: Mapped[str] = mapped_column(sa.String(200))
    upload_bytes: Mapped[int] = mapped_column(sa.BigInteger)
    state: Mapped[str] = mapped_column(sa.String(16))
    progress: Mapped[float] = mapped_column(sa.Float, default=0.0)
    message: Mapped[str] = mapped_column(sa.String(500), default="")
    error: Mapped[str | None] = mapped_column(sa.Text, nullable=True)
    profile_id: Mapped[int | None] = mapped_column(sa.ForeignKey("profiles.id"), nullable=True)
    runner_host: Mapped[str] = mapped_column(sa.String(255))
    runner_pid: Mapped[int] = mapped_column(sa.Integer)
    runner_id: Mapped[str] = mapped_column(sa.String(64))
    created_by: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(nullable=True)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(nullable=True)


class RobotCheckVersion(Base):
    """One daily robot check of one robot: its friction each way and its gravity torque,
    with their uncertainties and the difference from the check before
    (:mod:`estimation.identify.robot_check`)."""

    __tablename__ = "robot_checks"
    __table_args__ = (sa.UniqueConstraint("robot_id", "version",
                                          name="uq_robot_checks_robot_version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[str] = mapped_column(sa.ForeignKey("robots.id"), index=True)
    version: Mapped[int] = mapped_column(sa.Integer)
    result: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    source: Mapped[str] = mapped_column(sa.String(32))
    created_by: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
