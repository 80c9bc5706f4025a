"""Robot checks: each daily check of a robot's own friction (both ways) and gravity torque,
versioned per robot, so the robot's page shows its history and every check the difference
from the one before.

Revision ID: 0006
Revises: 0005
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "robot_checks",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("robot_id", sa.String(64), sa.ForeignKey("robots.id"), nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("result", sa.JSON, nullable=False),
        sa.Column("source", sa.String(32), nullable=False),
        sa.Column("created_by", sa.Integer, sa.ForeignKey("users.id"), nullable=True),
        sa.Column("created_at", TS, nullable=False),
        sa.UniqueConstraint("robot_id", "version", name="uq_robot_checks_robot_version"),
    )
    op.create_index("ix_robot_checks_robot_id", "robot_checks", ["robot_id"])


def downgrade() -> None:
    op.drop_index("ix_robot_checks_robot_id", "robot_checks")
    op.drop_table("robot_checks")
