"""replays: a run linked to the run it replays

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17 18:11:42.280412
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("run", schema=None) as batch_op:
        batch_op.add_column(sa.Column("replay_of", sa.Integer(), nullable=True))
        batch_op.create_index(batch_op.f("ix_run_replay_of"), ["replay_of"], unique=False)
        batch_op.create_foreign_key("fk_run_replay_of_run", "run", ["replay_of"], ["id"])


def downgrade() -> None:
    with op.batch_alter_table("run", schema=None) as batch_op:
        batch_op.drop_constraint("fk_run_replay_of_run", type_="foreignkey")
        batch_op.drop_index(batch_op.f("ix_run_replay_of"))
        batch_op.drop_column("replay_of")
