"""clinical profile of a subject (no names; a person or a bench subject), medication state of a
session, consent on file

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-22 07:00:00.000000
"""

from __future__ import annotations

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

_PROFILE = (
    ("kind", "person"),
    ("sex", "undisclosed"),
    ("handedness", "unknown"),
    ("diagnosis", "unknown"),
    ("affected_side", "unknown"),
)


def upgrade() -> None:
    with op.batch_alter_table("subject", schema=None) as batch_op:
        batch_op.add_column(sa.Column("year_of_birth", sa.Integer(), nullable=True))
        for name, default in _PROFILE:
            batch_op.add_column(sa.Column(name, sqlmodel.sql.sqltypes.AutoString(), nullable=False, server_default=default))
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("medication_state", sqlmodel.sql.sqltypes.AutoString(), nullable=False, server_default="unknown")
        )
    op.create_table(
        "consent",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("form_version", sqlmodel.sql.sqltypes.AutoString(length=64), nullable=False),
        sa.Column("consented_on", sa.Date(), nullable=False),
        sa.Column("recorded_by", sqlmodel.sql.sqltypes.AutoString(), nullable=False),
        sa.Column("recorded_at", sqlmodel.sql.sqltypes.UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(["subject_id"], ["subject.id"]),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("consent", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_consent_subject_id"), ["subject_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("consent", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_consent_subject_id"))
    op.drop_table("consent")
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.drop_column("medication_state")
    with op.batch_alter_table("subject", schema=None) as batch_op:
        for name, _ in reversed(_PROFILE):
            batch_op.drop_column(name)
        batch_op.drop_column("year_of_birth")
