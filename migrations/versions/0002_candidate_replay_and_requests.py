"""Candidates: replay gripper openings and frame times, and when a simulation was requested.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12 11:05:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0002'
down_revision: str | None = '0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('candidates', schema=None) as batch_op:
        batch_op.add_column(sa.Column('replay_opening', sa.LargeBinary(), nullable=True))
        batch_op.add_column(sa.Column('replay_time', sa.LargeBinary(), nullable=True))
        batch_op.add_column(sa.Column('requested_at', sa.DateTime(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('candidates', schema=None) as batch_op:
        batch_op.drop_column('requested_at')
        batch_op.drop_column('replay_time')
        batch_op.drop_column('replay_opening')
