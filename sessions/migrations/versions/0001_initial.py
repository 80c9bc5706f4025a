"""Initial schema: users, subjects, robots, profiles, sessions, phases, events, chunks, metrics.

Revision ID: 0001
Revises:
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)
BIG_ID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "users",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("username", sa.String(64), nullable=False, unique=True),
        sa.Column("password_hash", sa.String(255), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("disabled", sa.Boolean, nullable=False),
        sa.Column("created_at", TS, nullable=False),
    )
    op.create_table(
        "subjects",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("code", sa.String(64), nullable=False, unique=True),
        sa.Column("body_mass_kg", sa.Float, nullable=False),
        sa.Column("foot_length_m", sa.Float, nullable=False),
        sa.Column("affected_side", sa.String(8), nullable=False),
        sa.Column("notes", sa.Text, nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("updated_at", TS, nullable=False),
    )
    op.create_table(
        "robots",
        sa.Column("id", sa.String(64), primary_key=True),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("created_at", TS, nullable=False),
    )
    op.create_table(
        "profiles",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("subject_id", sa.Integer, sa.ForeignKey("subjects.id"), nullable=False),
        sa.Column("robot_id", sa.String(64), sa.ForeignKey("robots.id"), nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("profile", sa.JSON, nullable=False),
        sa.Column("source", sa.String(32), nullable=False),
        sa.Column("recording", sa.JSON, nullable=True),
        sa.Column("fit_quality", sa.JSON, nullable=True),
        sa.Column("created_by", sa.Integer, sa.ForeignKey("users.id"), nullable=True),
        sa.Column("created_at", TS, nullable=False),
        sa.UniqueConstraint("subject_id", "robot_id", "version",
                            name="uq_profiles_subject_robot_version"),
    )
    op.create_index("ix_profiles_subject_id", "profiles", ["subject_id"])
    op.create_table(
        "sessions",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("subject_id", sa.Integer, sa.ForeignKey("subjects.id"), nullable=False),
        sa.Column("robot_id", sa.String(64), sa.ForeignKey("robots.id"), nullable=False),
        sa.Column("estimator", sa.String(64), nullable=False),
        sa.Column("params", sa.JSON, nullable=False),
        sa.Column("profile_id", sa.Integer, sa.ForeignKey("profiles.id"), nullable=True),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("started_at", TS, nullable=False),
        sa.Column("ended_at", TS, nullable=True),
        sa.Column("first_sample_t_s", sa.Float, nullable=True),
        sa.Column("last_sample_t_s", sa.Float, nullable=True),
        sa.Column("n_samples", sa.BigInteger, nullable=False),
        sa.Column("recorder_host", sa.String(255), nullable=True),
        sa.Column("recorder_pid", sa.Integer, nullable=True),
        sa.Column("recorder_heartbeat_at", TS, nullable=True),
        sa.Column("metrics_stale", sa.Boolean, nullable=False),
        sa.Column("created_by", sa.Integer, sa.ForeignKey("users.id"), nullable=True),
    )
    op.create_index("uq_sessions_live_robot", "sessions", ["robot_id"], unique=True,
                    sqlite_where=sa.text("status = 'live'"),
                    postgresql_where=sa.text("status = 'live'"))
    op.create_index("ix_sessions_subject_started", "sessions", ["subject_id", "started_at"])
    op.create_table(
        "phases",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("session_id", sa.Integer, sa.ForeignKey("sessions.id"), nullable=False),
        sa.Column("index", sa.Integer, nullable=False),
        sa.Column("mode", sa.String(32), nullable=False),
        sa.Column("k_v", sa.Float, nullable=True),
        sa.Column("b_v", sa.Float, nullable=True),
        sa.Column("t_start_s", sa.Float, nullable=False),
        sa.Column("t_end_s", sa.Float, nullable=True),
    )
    op.create_index("ix_phases_session_id", "phases", ["session_id"])
    op.create_table(
        "events",
        sa.Column("id", BIG_ID, primary_key=True),
        sa.Column("session_id", sa.Integer, sa.ForeignKey("sessions.id"), nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("t_s", sa.Float, nullable=True),
        sa.Column("payload", sa.JSON, nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("created_by", sa.Integer, sa.ForeignKey("users.id"), nullable=True),
    )
    op.create_index("ix_events_session_id", "events", ["session_id"])
    op.create_table(
        "chunks",
        sa.Column("id", BIG_ID, primary_key=True),
        sa.Column("session_id", sa.Integer, sa.ForeignKey("sessions.id"), nullable=False),
        sa.Column("seq0", sa.BigInteger, nullable=False),
        sa.Column("seq1", sa.BigInteger, nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
        sa.Column("t0_s", sa.Float, nullable=False),
        sa.Column("t1_s", sa.Float, nullable=False),
        sa.Column("codec", sa.String(16), nullable=False),
        sa.Column("data", sa.LargeBinary, nullable=False),
    )
    op.create_index("ix_chunks_session_t0", "chunks", ["session_id", "t0_s"])
    op.create_table(
        "metrics",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("session_id", sa.Integer, sa.ForeignKey("sessions.id"), nullable=False),
        sa.Column("phase_id", sa.Integer, sa.ForeignKey("phases.id"), nullable=True),
        sa.Column("label", sa.String(32), nullable=False),
        sa.Column("values", sa.JSON, nullable=False),
        sa.Column("computed_at", TS, nullable=False),
    )
    op.create_index("ix_metrics_session_id", "metrics", ["session_id"])


def downgrade() -> None:
    for table in ("metrics", "chunks", "events", "phases", "sessions", "profiles", "robots",
                  "subjects", "users"):
        op.drop_table(table)
