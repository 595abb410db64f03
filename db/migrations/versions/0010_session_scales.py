"""clinical scales entered for a session (TETRAS and FTM upper-limb items, before and after)

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-22 09:00:00.000000
"""

from __future__ import annotations

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "scalerating",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("scale", sqlmodel.sql.sqltypes.AutoString(length=16), nullable=False),
        sa.Column("timepoint", sqlmodel.sql.sqltypes.AutoString(length=16), nullable=False),
        sa.Column("scores", sa.JSON(), nullable=False),
        sa.Column("notes", sqlmodel.sql.sqltypes.AutoString(length=2000), nullable=False),
        sa.Column("rated_by", sqlmodel.sql.sqltypes.AutoString(), nullable=False),
        sa.Column("rated_at", sqlmodel.sql.sqltypes.UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(["session_id"], ["session.id"]),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("scalerating", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_scalerating_session_id"), ["session_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("scalerating", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_scalerating_session_id"))
    op.drop_table("scalerating")
