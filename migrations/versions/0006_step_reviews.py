"""Step reviews: a second labeller accepts or rejects a committed step, with a reason (issue 20).

One row per (step, reviewer); deleting a step deletes its reviews. Downgrading drops the table.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-22 03:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0006'
down_revision: str | None = '0005'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('step_reviews',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('step_id', sa.Integer(), nullable=False),
    sa.Column('reviewer_id', sa.Integer(), nullable=False),
    sa.Column('verdict', sa.Enum('accepted', 'rejected', name='reviewverdict', native_enum=False,
                                 create_constraint=False, length=32), nullable=False),
    sa.Column('reason', sa.String(length=2000), nullable=True),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.Column('updated_at', sa.DateTime(), nullable=False),
    sa.ForeignKeyConstraint(['reviewer_id'], ['labelers.id'], name=op.f('fk_step_reviews_reviewer_id_labelers'),
                            ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['step_id'], ['steps.id'], name=op.f('fk_step_reviews_step_id_steps'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_step_reviews')),
    sa.UniqueConstraint('step_id', 'reviewer_id', name=op.f('uq_step_reviews_step_id_reviewer_id'))
    )
    with op.batch_alter_table('step_reviews', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_step_reviews_reviewer_id'), ['reviewer_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('step_reviews', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_step_reviews_reviewer_id'))
    op.drop_table('step_reviews')
