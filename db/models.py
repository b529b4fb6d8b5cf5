"""The knotlab database: labels, libraries, learned models, jobs and evaluations.

Arrays (rope states, clouds, weights, replay frames) are ``NumpyArray`` blobs that keep dtype and
shape; JSON columns hold small structured values. All timestamps are timezone-aware UTC.
Schema changes go through Alembic migrations (``migrations/``); ``tests/db`` checks that the
migrations and these models agree.

Array names and shapes (index letters: n = cloud points, k = rope nodes, t = replay frames,
g = grippers, d = feature dimensions; a rope *state* is whatever ``core.sim`` saves, kept opaque):

    Execution.initial_state, Step.state, FailureState.state, Candidate.outcome_state: rope states
    Step.cloud_xyz, FailureState.cloud_xyz                                           (n, 3)
    Candidate.replay_rope (t, k, 3), Candidate.replay_grippers (t, g, 4, 4) tool frames,
    Candidate.replay_opening (t, g) finger gaps, Candidate.replay_time (t,) seconds from the start
    TrainedModel.weights                                                             (d,)
"""

from __future__ import annotations

import datetime as dt
import enum
import hashlib
from typing import Any

import numpy as np
from sqlalchemy import BigInteger, Boolean, Float, ForeignKey, Index, Integer, String, Text, UniqueConstraint, false
from sqlalchemy.orm import Mapped, mapped_column, relationship, validates

from db.arrays import NumpyArray
from db.base import Base, str_enum, utcnow

__all__ = [
    "Base",
    "Candidate",
    "CandidateStatus",
    "EvaluationEpisode",
    "EvaluationRun",
    "Execution",
    "ExecutionSource",
    "ExecutionStatus",
    "FailureState",
    "FINISHED_JOB_STATUSES",
    "Job",
    "JobStatus",
    "Labeler",
    "Library",
    "RERUNNABLE_JOB_STATUSES",
    "Step",
    "StepReview",
    "ReviewVerdict",
    "TrainedModel",
    "start_digest",
]


def start_digest(state: np.ndarray) -> str:
    """What identifies a start state: the sha256 of its float64 values (equal states, equal digests)."""
    return hashlib.sha256(np.ascontiguousarray(state, np.float64).tobytes()).hexdigest()


class ExecutionStatus(enum.StrEnum):
    IN_PROGRESS = "in_progress"
    COMPLETE = "complete"  # ended in the goal knot
    FAILED = "failed"  # a state was marked as failure, or the step limit was reached
    ABANDONED = "abandoned"  # skipped / resampled by the labeler


class ExecutionSource(enum.StrEnum):
    HUMAN = "human"
    ORACLE = "oracle"


class CandidateStatus(enum.StrEnum):
    PENDING = "pending"
    RUNNING = "running"
    DONE = "done"
    ERROR = "error"


class ReviewVerdict(enum.StrEnum):
    ACCEPTED = "accepted"
    REJECTED = "rejected"


class JobStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"
    INTERRUPTED = "interrupted"  # the server stopped while the job was running


FINISHED_JOB_STATUSES = frozenset({JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED, JobStatus.INTERRUPTED})
RERUNNABLE_JOB_STATUSES = frozenset({JobStatus.FAILED, JobStatus.CANCELLED, JobStatus.INTERRUPTED})


class Labeler(Base):
    """A person (or the oracle) whose name is attached to every label they make."""

    __tablename__ = "labelers"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    display_name: Mapped[str | None] = mapped_column(String(128))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Library(Base):
    """A demonstration library file (HDF5) the executions were labelled against."""

    __tablename__ = "libraries"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128), unique=True)
    task: Mapped[str] = mapped_column(String(64), index=True)
    path: Mapped[str] = mapped_column(Text)
    sha256: Mapped[str] = mapped_column(String(64))
    n_segments: Mapped[int] = mapped_column(Integer)
    segment_names: Mapped[list[str]]
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Execution(Base):
    """One attempt to tie a knot from an initial state, step by step.

    ``version`` is SQLAlchemy's optimistic-concurrency counter: every UPDATE of the row checks and
    bumps it, so two writers that loaded the same version cannot both succeed (the loser gets
    ``sqlalchemy.orm.exc.StaleDataError``).
    """

    __tablename__ = "executions"

    id: Mapped[int] = mapped_column(primary_key=True)
    task: Mapped[str] = mapped_column(String(64), index=True)
    # Draw seeds of the benchmark sets and of the oracle's starts are 32-bit unsigned (migration 0003). SQLite's
    # INTEGER holds them already; elsewhere the column is a BIGINT.
    seed: Mapped[int | None] = mapped_column(BigInteger().with_variant(Integer(), "sqlite"))
    library_id: Mapped[int | None] = mapped_column(ForeignKey("libraries.id", ondelete="RESTRICT"), index=True)
    initial_state: Mapped[np.ndarray] = mapped_column(NumpyArray())
    # Set with initial_state: executions with equal digests started from the same state (agreement).
    start_digest: Mapped[str | None] = mapped_column(String(64), index=True)
    status: Mapped[ExecutionStatus] = mapped_column(
        str_enum(ExecutionStatus), default=ExecutionStatus.IN_PROGRESS, index=True
    )
    source: Mapped[ExecutionSource] = mapped_column(str_enum(ExecutionSource), default=ExecutionSource.HUMAN)
    step_limit: Mapped[int] = mapped_column(Integer)
    labeler_id: Mapped[int | None] = mapped_column(ForeignKey("labelers.id", ondelete="RESTRICT"), index=True)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    knot_type: Mapped[str | None] = mapped_column(String(64))
    failure_cause: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    finished_at: Mapped[dt.datetime | None]
    version: Mapped[int] = mapped_column(Integer)

    library: Mapped[Library | None] = relationship()
    labeler: Mapped[Labeler | None] = relationship()
    steps: Mapped[list[Step]] = relationship(
        back_populates="execution",
        order_by="Step.index",
        cascade="all, delete-orphan",
        passive_deletes=True,
    )

    __mapper_args__ = {"version_id_col": version}

    @validates("initial_state")
    def _set_start_digest(self, key: str, state: np.ndarray) -> np.ndarray:
        self.start_digest = start_digest(state)
        return state


class Step(Base):
    """A state reached during an execution and, once committed, the action the labeler chose."""

    __tablename__ = "steps"
    __table_args__ = (UniqueConstraint("execution_id", "index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    execution_id: Mapped[int] = mapped_column(ForeignKey("executions.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(Integer)
    state: Mapped[np.ndarray] = mapped_column(NumpyArray())
    cloud_xyz: Mapped[np.ndarray] = mapped_column(NumpyArray())
    action: Mapped[str | None] = mapped_column(String(128))  # committed segment name
    result_is_knot: Mapped[bool | None] = mapped_column(Boolean)  # did the committed action tie it?
    # Committed without claiming it is the best action: training sets no margins at this state.
    unsure: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    labeler_id: Mapped[int | None] = mapped_column(ForeignKey("labelers.id", ondelete="RESTRICT"), index=True)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    committed_at: Mapped[dt.datetime | None]

    execution: Mapped[Execution] = relationship(back_populates="steps")
    labeler: Mapped[Labeler | None] = relationship()
    candidates: Mapped[list[Candidate]] = relationship(
        back_populates="step",
        order_by="Candidate.rank",
        cascade="all, delete-orphan",
        passive_deletes=True,
    )
    reviews: Mapped[list[StepReview]] = relationship(
        back_populates="step",
        order_by="StepReview.id",
        cascade="all, delete-orphan",
        passive_deletes=True,
    )


REVIEW_REASON_MAX = 2000  # characters; a reason is a sentence or two, not an essay


class StepReview(Base):
    """A second labeller's verdict on a committed step (never the step's own labeller's).

    One row per (step, reviewer): reviewing again replaces the verdict. A rejection carries a reason.
    """

    __tablename__ = "step_reviews"
    __table_args__ = (UniqueConstraint("step_id", "reviewer_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    step_id: Mapped[int] = mapped_column(ForeignKey("steps.id", ondelete="CASCADE"))
    reviewer_id: Mapped[int] = mapped_column(ForeignKey("labelers.id", ondelete="RESTRICT"), index=True)
    verdict: Mapped[ReviewVerdict] = mapped_column(str_enum(ReviewVerdict))
    reason: Mapped[str | None] = mapped_column(String(REVIEW_REASON_MAX))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    step: Mapped[Step] = relationship(back_populates="reviews")
    reviewer: Mapped[Labeler] = relationship()


class Candidate(Base):
    """A library segment offered for a step: its cheap registration cost and simulated outcome."""

    __tablename__ = "candidates"
    __table_args__ = (UniqueConstraint("step_id", "segment_name"), Index(None, "step_id", "rank"))

    id: Mapped[int] = mapped_column(primary_key=True)
    step_id: Mapped[int] = mapped_column(ForeignKey("steps.id", ondelete="CASCADE"))
    rank: Mapped[int] = mapped_column(Integer)  # 0 = lowest registration cost
    segment_name: Mapped[str] = mapped_column(String(128))
    registration_cost: Mapped[float] = mapped_column(Float)
    cost_components: Mapped[dict[str, Any] | None]
    sim_status: Mapped[CandidateStatus] = mapped_column(str_enum(CandidateStatus), default=CandidateStatus.PENDING)
    knot_type: Mapped[str | None] = mapped_column(String(64))
    n_crossings: Mapped[int | None] = mapped_column(Integer)
    failure_cause: Mapped[str | None] = mapped_column(Text)
    error: Mapped[str | None] = mapped_column(Text)
    outcome_state: Mapped[np.ndarray | None] = mapped_column(NumpyArray())
    replay_rope: Mapped[np.ndarray | None] = mapped_column(NumpyArray())
    replay_grippers: Mapped[np.ndarray | None] = mapped_column(NumpyArray())
    replay_opening: Mapped[np.ndarray | None] = mapped_column(NumpyArray())
    replay_time: Mapped[np.ndarray | None] = mapped_column(NumpyArray())
    # The pull test's verdict (core.sim.pull.PullVerdict.to_dict()) when the loose knot was the
    # task's goal and nothing failed; None otherwise, and on rows simulated before the pull test.
    pull_verdict: Mapped[dict[str, Any] | None]
    pull_replay_from: Mapped[int | None] = mapped_column(Integer)  # first replay frame of the pull
    # Set when a labeler asked for the simulation; a pending candidate with it set is queued (and
    # is queued again after a restart).
    requested_at: Mapped[dt.datetime | None]
    sim_seconds: Mapped[float | None] = mapped_column(Float)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    step: Mapped[Step] = relationship(back_populates="candidates")


class FailureState(Base):
    """A state a labeler marked as failure (no action can recover it); used as a negative label."""

    __tablename__ = "failure_states"

    id: Mapped[int] = mapped_column(primary_key=True)
    task: Mapped[str] = mapped_column(String(64), index=True)
    # Failure labels outlive the execution they came from, hence SET NULL.
    execution_id: Mapped[int | None] = mapped_column(ForeignKey("executions.id", ondelete="SET NULL"), index=True)
    step_id: Mapped[int | None] = mapped_column(ForeignKey("steps.id", ondelete="SET NULL"))
    state: Mapped[np.ndarray] = mapped_column(NumpyArray())
    cloud_xyz: Mapped[np.ndarray] = mapped_column(NumpyArray())
    labeler_id: Mapped[int | None] = mapped_column(ForeignKey("labelers.id", ondelete="RESTRICT"), index=True)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    execution: Mapped[Execution | None] = relationship()
    step: Mapped[Step | None] = relationship()
    labeler: Mapped[Labeler | None] = relationship()


class TrainedModel(Base):
    """MMQE weights with everything needed to say what they were trained on."""

    __tablename__ = "trained_models"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str | None] = mapped_column(String(128))
    task: Mapped[str] = mapped_column(String(64), index=True)
    feature_set: Mapped[str] = mapped_column(String(128))
    C: Mapped[float] = mapped_column(Float)
    D: Mapped[float] = mapped_column(Float)
    weights: Mapped[np.ndarray] = mapped_column(NumpyArray())
    parameters: Mapped[dict[str, Any]] = mapped_column(default=dict)
    # Which labels: {"execution_ids": [...], "failure_state_ids": [...], ...}.
    label_snapshot: Mapped[dict[str, Any]] = mapped_column(default=dict)
    n_labelled_steps: Mapped[int] = mapped_column(Integer, default=0)  # x axis of learning curves
    library_id: Mapped[int | None] = mapped_column(ForeignKey("libraries.id", ondelete="RESTRICT"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    provenance: Mapped[dict[str, Any]] = mapped_column(default=dict)  # git revision, versions, host
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    library: Mapped[Library | None] = relationship()


class Job(Base):
    """A background job (train, evaluate, auto_label, ...) and its whole lifecycle.

    Status moves queued -> running -> succeeded / failed / cancelled, or -> interrupted when the
    server stopped while it ran. Reruns are new rows pointing back via ``rerun_of_id``; a job with
    ``after_job_id`` waits until that job succeeded (and is cancelled if it did not).
    """

    __tablename__ = "jobs"
    __table_args__ = (Index(None, "status", "id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(64), index=True)
    params: Mapped[dict[str, Any]] = mapped_column(default=dict)
    status: Mapped[JobStatus] = mapped_column(str_enum(JobStatus), default=JobStatus.QUEUED)
    progress: Mapped[float] = mapped_column(Float, default=0.0)  # 0..1
    message: Mapped[str | None] = mapped_column(Text)
    result: Mapped[dict[str, Any] | None]
    error: Mapped[str | None] = mapped_column(Text)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("labelers.id", ondelete="SET NULL"))
    rerun_of_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    after_job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    # Deduplicates automatically enqueued jobs (e.g. "retrain:overhand:3:train"); NULL for the rest.
    trigger: Mapped[str | None] = mapped_column(String(128), unique=True)
    worker_pid: Mapped[int | None] = mapped_column(Integer)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    started_at: Mapped[dt.datetime | None]
    finished_at: Mapped[dt.datetime | None]
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    created_by: Mapped[Labeler | None] = relationship()


class EvaluationRun(Base):
    """One policy evaluated on one benchmark state set; the summary of its episodes."""

    __tablename__ = "evaluation_runs"

    id: Mapped[int] = mapped_column(primary_key=True)
    policy: Mapped[str] = mapped_column(String(64), index=True)
    policy_params: Mapped[dict[str, Any]] = mapped_column(default=dict)
    task: Mapped[str] = mapped_column(String(64), index=True)
    state_set: Mapped[str] = mapped_column(String(64))  # e.g. "evaluation", "holdout"
    model_id: Mapped[int | None] = mapped_column(ForeignKey("trained_models.id", ondelete="SET NULL"), index=True)
    n_episodes: Mapped[int] = mapped_column(Integer)
    n_success: Mapped[int] = mapped_column(Integer)
    success_rate: Mapped[float] = mapped_column(Float)
    wilson_low: Mapped[float] = mapped_column(Float)  # 95% Wilson interval
    wilson_high: Mapped[float] = mapped_column(Float)
    mean_actions: Mapped[float | None] = mapped_column(Float)
    wall_time_seconds: Mapped[float | None] = mapped_column(Float)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    model: Mapped[TrainedModel | None] = relationship()
    episodes: Mapped[list[EvaluationEpisode]] = relationship(
        back_populates="run",
        order_by="EvaluationEpisode.index",
        cascade="all, delete-orphan",
        passive_deletes=True,
    )


class EvaluationEpisode(Base):
    __tablename__ = "evaluation_episodes"
    __table_args__ = (UniqueConstraint("run_id", "index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("evaluation_runs.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(Integer)  # index into the benchmark state set
    success: Mapped[bool] = mapped_column(Boolean)
    n_actions: Mapped[int] = mapped_column(Integer)
    knot_type: Mapped[str | None] = mapped_column(String(64))
    failure_cause: Mapped[str | None] = mapped_column(Text)
    wall_time_seconds: Mapped[float | None] = mapped_column(Float)

    run: Mapped[EvaluationRun] = relationship(back_populates="episodes")
