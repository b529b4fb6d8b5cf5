"""Executions: the start digest, what identifies a start state, so that executions of two labellers
from the same state can be compared (agreement, issue 20). Existing rows get the digest of their
initial state.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-22 05:40:00.000000
"""

import hashlib
from collections.abc import Sequence

import numpy as np
import sqlalchemy as sa
from alembic import op

from db.arrays import decode_array

revision: str = '0007'
down_revision: str | None = '0006'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _digest(blob: bytes) -> str:
    # db.models.start_digest as of this revision (a migration does not follow later code)
    return hashlib.sha256(np.ascontiguousarray(decode_array(blob), np.float64).tobytes()).hexdigest()


def upgrade() -> None:
    with op.batch_alter_table('executions', schema=None) as batch_op:
        batch_op.add_column(sa.Column('start_digest', sa.String(length=64), nullable=True))
        batch_op.create_index(batch_op.f('ix_executions_start_digest'), ['start_digest'], unique=False)
    connection = op.get_bind()
    rows = connection.execute(sa.text("SELECT id, initial_state FROM executions")).all()
    for execution_id, blob in rows:
        connection.execute(sa.text("UPDATE executions SET start_digest = :d WHERE id = :i"),
                           {"d": _digest(blob), "i": execution_id})


def downgrade() -> None:
    with op.batch_alter_table('executions', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_executions_start_digest'))
        batch_op.drop_column('start_digest')
