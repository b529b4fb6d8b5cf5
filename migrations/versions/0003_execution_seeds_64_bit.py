"""Executions: ``seed`` holds 32-bit unsigned draw seeds (the oracle's starts, as ``knotlab label --auto``).

SQLite's INTEGER is 64-bit already (and the model keeps it INTEGER there); other databases get a BIGINT.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17 12:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0003'
down_revision: str | None = '0002'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    if op.get_bind().dialect.name != 'sqlite':
        op.alter_column('executions', 'seed', type_=sa.BigInteger(), existing_type=sa.Integer(), existing_nullable=True)


def downgrade() -> None:
    if op.get_bind().dialect.name != 'sqlite':
        op.alter_column('executions', 'seed', type_=sa.Integer(), existing_type=sa.BigInteger(), existing_nullable=True)
