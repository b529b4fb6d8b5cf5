"""Initial schema: labelers, libraries, executions, steps, candidates, failure states,
trained models, jobs, evaluation runs and episodes.

Arrays are NumPy blobs (LargeBinary, see db/arrays.py); timestamps naive UTC (db/base.py).

Revision ID: 0001
Revises:
Create Date: 2026-12-12 10:20:31.090627
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0001'
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('labelers',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=64), nullable=False),
    sa.Column('display_name', sa.String(length=128), nullable=True),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_labelers')),
    sa.UniqueConstraint('name', name=op.f('uq_labelers_name'))
    )
    op.create_table('libraries',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=128), nullable=False),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('path', sa.Text(), nullable=False),
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('n_segments', sa.Integer(), nullable=False),
    sa.Column('segment_names', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_libraries')),
    sa.UniqueConstraint('name', name=op.f('uq_libraries_name'))
    )
    with op.batch_alter_table('libraries', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_libraries_task'), ['task'], unique=False)

    op.create_table('jobs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=64), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('status', sa.Enum('queued', 'running', 'succeeded', 'failed', 'cancelled', 'interrupted', name='jobstatus', native_enum=False, length=32), nullable=False),
    sa.Column('progress', sa.Float(), nullable=False),
    sa.Column('message', sa.Text(), nullable=True),
    sa.Column('result', sa.JSON(), nullable=True),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('cancel_requested', sa.Boolean(), nullable=False),
    sa.Column('created_by_id', sa.Integer(), nullable=True),
    sa.Column('rerun_of_id', sa.Integer(), nullable=True),
    sa.Column('after_job_id', sa.Integer(), nullable=True),
    sa.Column('trigger', sa.String(length=128), nullable=True),
    sa.Column('worker_pid', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.Column('started_at', sa.DateTime(), nullable=True),
    sa.Column('finished_at', sa.DateTime(), nullable=True),
    sa.Column('updated_at', sa.DateTime(), nullable=False),
    sa.ForeignKeyConstraint(['after_job_id'], ['jobs.id'], name=op.f('fk_jobs_after_job_id_jobs'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['created_by_id'], ['labelers.id'], name=op.f('fk_jobs_created_by_id_labelers'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['rerun_of_id'], ['jobs.id'], name=op.f('fk_jobs_rerun_of_id_jobs'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_jobs')),
    sa.UniqueConstraint('trigger', name=op.f('uq_jobs_trigger'))
    )
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_jobs_kind'), ['kind'], unique=False)
        batch_op.create_index(batch_op.f('ix_jobs_status_id'), ['status', 'id'], unique=False)

    op.create_table('executions',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('seed', sa.Integer(), nullable=True),
    sa.Column('library_id', sa.Integer(), nullable=True),
    sa.Column('initial_state', sa.LargeBinary(), nullable=False),
    sa.Column('status', sa.Enum('in_progress', 'complete', 'failed', 'abandoned', name='executionstatus', native_enum=False, length=32), nullable=False),
    sa.Column('source', sa.Enum('human', 'oracle', name='executionsource', native_enum=False, length=32), nullable=False),
    sa.Column('step_limit', sa.Integer(), nullable=False),
    sa.Column('labeler_id', sa.Integer(), nullable=True),
    sa.Column('job_id', sa.Integer(), nullable=True),
    sa.Column('knot_type', sa.String(length=64), nullable=True),
    sa.Column('failure_cause', sa.Text(), nullable=True),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.Column('updated_at', sa.DateTime(), nullable=False),
    sa.Column('finished_at', sa.DateTime(), nullable=True),
    sa.Column('version', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['jobs.id'], name=op.f('fk_executions_job_id_jobs'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['labeler_id'], ['labelers.id'], name=op.f('fk_executions_labeler_id_labelers'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['library_id'], ['libraries.id'], name=op.f('fk_executions_library_id_libraries'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_executions'))
    )
    with op.batch_alter_table('executions', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_executions_labeler_id'), ['labeler_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_executions_library_id'), ['library_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_executions_status'), ['status'], unique=False)
        batch_op.create_index(batch_op.f('ix_executions_task'), ['task'], unique=False)

    op.create_table('trained_models',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=128), nullable=True),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('feature_set', sa.String(length=128), nullable=False),
    sa.Column('C', sa.Float(), nullable=False),
    sa.Column('D', sa.Float(), nullable=False),
    sa.Column('weights', sa.LargeBinary(), nullable=False),
    sa.Column('parameters', sa.JSON(), nullable=False),
    sa.Column('label_snapshot', sa.JSON(), nullable=False),
    sa.Column('n_labelled_steps', sa.Integer(), nullable=False),
    sa.Column('library_id', sa.Integer(), nullable=True),
    sa.Column('job_id', sa.Integer(), nullable=True),
    sa.Column('provenance', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['jobs.id'], name=op.f('fk_trained_models_job_id_jobs'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['library_id'], ['libraries.id'], name=op.f('fk_trained_models_library_id_libraries'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_trained_models'))
    )
    with op.batch_alter_table('trained_models', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_trained_models_task'), ['task'], unique=False)

    op.create_table('evaluation_runs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('policy', sa.String(length=64), nullable=False),
    sa.Column('policy_params', sa.JSON(), nullable=False),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('state_set', sa.String(length=64), nullable=False),
    sa.Column('model_id', sa.Integer(), nullable=True),
    sa.Column('n_episodes', sa.Integer(), nullable=False),
    sa.Column('n_success', sa.Integer(), nullable=False),
    sa.Column('success_rate', sa.Float(), nullable=False),
    sa.Column('wilson_low', sa.Float(), nullable=False),
    sa.Column('wilson_high', sa.Float(), nullable=False),
    sa.Column('mean_actions', sa.Float(), nullable=True),
    sa.Column('wall_time_seconds', sa.Float(), nullable=True),
    sa.Column('job_id', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['jobs.id'], name=op.f('fk_evaluation_runs_job_id_jobs'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['model_id'], ['trained_models.id'], name=op.f('fk_evaluation_runs_model_id_trained_models'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_evaluation_runs'))
    )
    with op.batch_alter_table('evaluation_runs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_evaluation_runs_model_id'), ['model_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_evaluation_runs_policy'), ['policy'], unique=False)
        batch_op.create_index(batch_op.f('ix_evaluation_runs_task'), ['task'], unique=False)

    op.create_table('steps',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('execution_id', sa.Integer(), nullable=False),
    sa.Column('index', sa.Integer(), nullable=False),
    sa.Column('state', sa.LargeBinary(), nullable=False),
    sa.Column('cloud_xyz', sa.LargeBinary(), nullable=False),
    sa.Column('action', sa.String(length=128), nullable=True),
    sa.Column('result_is_knot', sa.Boolean(), nullable=True),
    sa.Column('labeler_id', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.Column('committed_at', sa.DateTime(), nullable=True),
    sa.ForeignKeyConstraint(['execution_id'], ['executions.id'], name=op.f('fk_steps_execution_id_executions'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['labeler_id'], ['labelers.id'], name=op.f('fk_steps_labeler_id_labelers'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_steps')),
    sa.UniqueConstraint('execution_id', 'index', name=op.f('uq_steps_execution_id_index'))
    )
    with op.batch_alter_table('steps', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_steps_labeler_id'), ['labeler_id'], unique=False)

    op.create_table('candidates',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('step_id', sa.Integer(), nullable=False),
    sa.Column('rank', sa.Integer(), nullable=False),
    sa.Column('segment_name', sa.String(length=128), nullable=False),
    sa.Column('registration_cost', sa.Float(), nullable=False),
    sa.Column('cost_components', sa.JSON(), nullable=True),
    sa.Column('sim_status', sa.Enum('pending', 'running', 'done', 'error', name='candidatestatus', native_enum=False, length=32), nullable=False),
    sa.Column('knot_type', sa.String(length=64), nullable=True),
    sa.Column('n_crossings', sa.Integer(), nullable=True),
    sa.Column('failure_cause', sa.Text(), nullable=True),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('outcome_state', sa.LargeBinary(), nullable=True),
    sa.Column('replay_rope', sa.LargeBinary(), nullable=True),
    sa.Column('replay_grippers', sa.LargeBinary(), nullable=True),
    sa.Column('sim_seconds', sa.Float(), nullable=True),
    sa.Column('updated_at', sa.DateTime(), nullable=False),
    sa.ForeignKeyConstraint(['step_id'], ['steps.id'], name=op.f('fk_candidates_step_id_steps'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_candidates')),
    sa.UniqueConstraint('step_id', 'segment_name', name=op.f('uq_candidates_step_id_segment_name'))
    )
    with op.batch_alter_table('candidates', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_candidates_step_id_rank'), ['step_id', 'rank'], unique=False)

    op.create_table('evaluation_episodes',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=False),
    sa.Column('index', sa.Integer(), nullable=False),
    sa.Column('success', sa.Boolean(), nullable=False),
    sa.Column('n_actions', sa.Integer(), nullable=False),
    sa.Column('knot_type', sa.String(length=64), nullable=True),
    sa.Column('failure_cause', sa.Text(), nullable=True),
    sa.Column('wall_time_seconds', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['run_id'], ['evaluation_runs.id'], name=op.f('fk_evaluation_episodes_run_id_evaluation_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_evaluation_episodes')),
    sa.UniqueConstraint('run_id', 'index', name=op.f('uq_evaluation_episodes_run_id_index'))
    )
    op.create_table('failure_states',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('execution_id', sa.Integer(), nullable=True),
    sa.Column('step_id', sa.Integer(), nullable=True),
    sa.Column('state', sa.LargeBinary(), nullable=False),
    sa.Column('cloud_xyz', sa.LargeBinary(), nullable=False),
    sa.Column('labeler_id', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.ForeignKeyConstraint(['execution_id'], ['executions.id'], name=op.f('fk_failure_states_execution_id_executions'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['labeler_id'], ['labelers.id'], name=op.f('fk_failure_states_labeler_id_labelers'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['step_id'], ['steps.id'], name=op.f('fk_failure_states_step_id_steps'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_failure_states'))
    )
    with op.batch_alter_table('failure_states', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_failure_states_execution_id'), ['execution_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_failure_states_labeler_id'), ['labeler_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_failure_states_task'), ['task'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('failure_states', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_failure_states_task'))
        batch_op.drop_index(batch_op.f('ix_failure_states_labeler_id'))
        batch_op.drop_index(batch_op.f('ix_failure_states_execution_id'))

    op.drop_table('failure_states')
    op.drop_table('evaluation_episodes')
    with op.batch_alter_table('candidates', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_candidates_step_id_rank'))

    op.drop_table('candidates')
    with op.batch_alter_table('steps', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_steps_labeler_id'))

    op.drop_table('steps')
    with op.batch_alter_table('evaluation_runs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_evaluation_runs_task'))
        batch_op.drop_index(batch_op.f('ix_evaluation_runs_policy'))
        batch_op.drop_index(batch_op.f('ix_evaluation_runs_model_id'))

    op.drop_table('evaluation_runs')
    with op.batch_alter_table('trained_models', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_trained_models_task'))

    op.drop_table('trained_models')
    with op.batch_alter_table('executions', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_executions_task'))
        batch_op.drop_index(batch_op.f('ix_executions_status'))
        batch_op.drop_index(batch_op.f('ix_executions_library_id'))
        batch_op.drop_index(batch_op.f('ix_executions_labeler_id'))

    op.drop_table('executions')
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_jobs_status_id'))
        batch_op.drop_index(batch_op.f('ix_jobs_kind'))

    op.drop_table('jobs')
    with op.batch_alter_table('libraries', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_libraries_task'))

    op.drop_table('libraries')
    op.drop_table('labelers')
