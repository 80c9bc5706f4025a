"""Identification jobs: an upload's identification runs in the background and its state,
progress, error and resulting profile version are kept here, so any API process can answer
for it and a finished job's result survives a restart.

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "identification_jobs",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("subject_id", sa.Integer, sa.ForeignKey("subjects.id"), nullable=False),
        sa.Column("robot_id", sa.String(64), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("method", sa.String(16), nullable=False),
        sa.Column("kv_nm_per_rad", sa.Float, nullable=False),
        sa.Column("bv_nm_s_per_rad", sa.Float, nullable=False),
        sa.Column("filename", sa.String(200), nullable=False),
        sa.Column("upload_bytes", sa.BigInteger, nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("progress", sa.Float, nullable=False),
        sa.Column("message", sa.String(500), nullable=False),
        sa.Column("error", sa.Text, nullable=True),
        sa.Column("profile_id", sa.Integer, sa.ForeignKey("profiles.id"), nullable=True),
        sa.Column("runner_host", sa.String(255), nullable=False),
        sa.Column("runner_pid", sa.Integer, nullable=False),
        sa.Column("runner_id", sa.String(64), nullable=False),
        sa.Column("created_by", sa.Integer, sa.ForeignKey("users.id"), nullable=True),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("started_at", TS, nullable=True),
        sa.Column("updated_at", TS, nullable=False),
        sa.Column("finished_at", TS, nullable=True),
    )
    op.create_index("ix_identification_jobs_subject_id", "identification_jobs", ["subject_id"])
    op.create_index("ix_identification_jobs_user_state", "identification_jobs",
                    ["created_by", "state"])


def downgrade() -> None:
    op.drop_index("ix_identification_jobs_user_state", "identification_jobs")
    op.drop_index("ix_identification_jobs_subject_id", "identification_jobs")
    op.drop_table("identification_jobs")
