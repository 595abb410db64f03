"""protocols as plans, runs linked to their block

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 17:50:24.058494
"""

from __future__ import annotations

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "protocol",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("state", sqlmodel.sql.sqltypes.AutoString(), nullable=False),
        sa.Column("plan", sa.JSON(), nullable=False),
        sa.Column("blocks", sa.JSON(), nullable=False),
        sa.Column("next_block", sa.Integer(), nullable=False),
        sa.Column("seed", sa.Integer(), nullable=True),
        sa.Column("blind", sa.Boolean(), nullable=False),
        sa.Column("reason", sqlmodel.sql.sqltypes.AutoString(), nullable=False),
        sa.Column("summary", sa.JSON(), nullable=False),
        sa.Column("created_by", sqlmodel.sql.sqltypes.AutoString(), nullable=False),
        sa.Column("created_at", sqlmodel.sql.sqltypes.UTCDateTime(), nullable=False),
        sa.Column("started_at", sqlmodel.sql.sqltypes.UTCDateTime(), nullable=True),
        sa.Column("ended_at", sqlmodel.sql.sqltypes.UTCDateTime(), nullable=True),
        sa.Column("unblinded_by", sqlmodel.sql.sqltypes.AutoString(), nullable=True),
        sa.Column("unblinded_at", sqlmodel.sql.sqltypes.UTCDateTime(), nullable=True),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["session.id"],
        ),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("protocol", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_protocol_session_id"), ["session_id"], unique=False)
        batch_op.create_index(batch_op.f("ix_protocol_state"), ["state"], unique=False)

    with op.batch_alter_table("run", schema=None) as batch_op:
        batch_op.add_column(sa.Column("protocol_id", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("protocol_block", sa.Integer(), nullable=True))
        batch_op.create_index(batch_op.f("ix_run_protocol_id"), ["protocol_id"], unique=False)
        batch_op.create_foreign_key("fk_run_protocol_id_protocol", "protocol", ["protocol_id"], ["id"])


def downgrade() -> None:
    with op.batch_alter_table("run", schema=None) as batch_op:
        batch_op.drop_constraint("fk_run_protocol_id_protocol", type_="foreignkey")
        batch_op.drop_index(batch_op.f("ix_run_protocol_id"))
        batch_op.drop_column("protocol_block")
        batch_op.drop_column("protocol_id")

    with op.batch_alter_table("protocol", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_protocol_state"))
        batch_op.drop_index(batch_op.f("ix_protocol_session_id"))

    op.drop_table("protocol")
