"""Candidates: the pull test's verdict and where the pull starts in the replay (issue 21).

Rows simulated before keep NULL in both: the app judges them by the loose knot, marked as such.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 08:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0004'
down_revision: str | None = '0003'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('candidates', schema=None) as batch_op:
        batch_op.add_column(sa.Column('pull_verdict', sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column('pull_replay_from', sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('candidates', schema=None) as batch_op:
        batch_op.drop_column('pull_replay_from')
        batch_op.drop_column('pull_verdict')
