"""a session's actuator checks (exo-on against exo-off 3-12 Hz power at rest)

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-22 09:30:00.000000
"""

from __future__ import annotations

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "actuatorcheck",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("off_run_id", sa.Integer(), nullable=False),
        sa.Column("ratio", sa.JSON(), nullable=False),
        sa.Column("max_ratio", sa.Float(), nullable=False),
        sa.Column("passed", sa.Boolean(), nullable=False),
        sa.Column("message", sqlmodel.sql.sqltypes.AutoString(), nullable=False),
        sa.Column("by", sqlmodel.sql.sqltypes.AutoString(), nullable=False),
        sa.Column("at", sqlmodel.sql.sqltypes.UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(["off_run_id"], ["run.id"]),
        sa.ForeignKeyConstraint(["run_id"], ["run.id"]),
        sa.ForeignKeyConstraint(["session_id"], ["session.id"]),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("actuatorcheck", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_actuatorcheck_session_id"), ["session_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("actuatorcheck", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_actuatorcheck_session_id"))
    op.drop_table("actuatorcheck")
