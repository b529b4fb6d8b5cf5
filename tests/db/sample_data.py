"""Realistic rows for tests: labelled executions with candidates, and failure states."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
from sqlalchemy.orm import Session

from db.models import (
    Candidate,
    CandidateStatus,
    Execution,
    ExecutionSource,
    ExecutionStatus,
    FailureState,
    Labeler,
    Library,
    Step,
)

SEGMENTS = [f"demo{k}-seg{j:02d}" for k in range(3) for j in range(3)]
# what core.sim.pull.PullVerdict.to_dict() stores for a knot that held (rank-0 candidates carry it)
PULL_VERDICT = {"goal": "overhand", "knot_over": "overhand", "knot_under": "overhand", "pulled_distance": 0.2,
                "distance": 0.2, "slipped": False, "flips": 0, "max_penetration": 0.001, "failure": None,
                "n_crossings": 3, "left_table": False, "wall_seconds": 1.4, "passed": True, "reason": None}


@dataclass
class SampleIds:
    labelers: dict[str, int]
    library: int
    executions: list[int]
    failures: list[int]


def cloud(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    return rng.uniform(-0.5, 0.5, size=(n, 3))


def rope_state(rng: np.random.Generator, n_nodes: int = 50) -> np.ndarray:
    return rng.normal(size=(n_nodes, 13))  # positions, quaternions, velocities per capsule


def add_execution(
    session: Session,
    rng: np.random.Generator,
    *,
    task: str,
    labeler: Labeler,
    library: Library,
    n_steps: int,
    status: ExecutionStatus,
    seed: int,
    committed: int | None = None,
) -> Execution:
    """An execution with ``n_steps`` states, the first ``committed`` of them committed."""
    committed = n_steps if committed is None else committed
    execution = Execution(
        task=task,
        seed=seed,
        library=library,
        initial_state=rope_state(rng),
        status=status,
        source=ExecutionSource.HUMAN,
        step_limit=5,
        labeler=labeler,
    )
    for index in range(n_steps):
        step = Step(index=index, state=rope_state(rng), cloud_xyz=cloud(rng, 30 + index), labeler=labeler)
        costs = np.sort(rng.uniform(0.1, 2.0, size=4))
        for rank, cost in enumerate(costs):
            step.candidates.append(
                Candidate(
                    rank=rank,
                    segment_name=SEGMENTS[(index + rank) % len(SEGMENTS)],
                    registration_cost=float(cost),
                    cost_components={"fit_forward": float(cost) / 2, "bend_forward": float(cost) / 2},
                    sim_status=CandidateStatus.DONE if rank < 2 else CandidateStatus.PENDING,
                    knot_type="trefoil" if rank == 0 and index == n_steps - 1 else None,
                    n_crossings=3 if rank < 2 else None,
                    failure_cause="misgrasp" if rank == 1 else None,
                    pull_verdict=PULL_VERDICT if rank == 0 else None,
                )
            )
        if index < committed:
            step.action = step.candidates[0].segment_name
            step.result_is_knot = status == ExecutionStatus.COMPLETE and index == n_steps - 1
            step.committed_at = dt.datetime(2025, 1, 1, 12, index, tzinfo=dt.UTC)
        execution.steps.append(step)
    session.add(execution)
    return execution


def populate(session: Session, seed: int = 0) -> SampleIds:
    """Two labelers; overhand: one complete (3 steps), one in progress (2 of 3 committed);
    figure-eight: one complete (4 steps); failure states for both tasks."""
    rng = np.random.default_rng(seed)
    alice = Labeler(name="alice", display_name="Alice")
    bob = Labeler(name="bob")
    library = Library(
        name="overhand-v1",
        task="overhand",
        path="libraries/overhand.h5",
        sha256="0" * 64,
        n_segments=len(SEGMENTS),
        segment_names=SEGMENTS,
    )
    session.add_all([alice, bob, library])
    e1 = add_execution(
        session,
        rng,
        task="overhand",
        labeler=alice,
        library=library,
        n_steps=3,
        status=ExecutionStatus.COMPLETE,
        seed=11,
    )
    e2 = add_execution(
        session,
        rng,
        task="overhand",
        labeler=bob,
        library=library,
        n_steps=3,
        status=ExecutionStatus.IN_PROGRESS,
        seed=12,
        committed=2,
    )
    e3 = add_execution(
        session,
        rng,
        task="figure_eight",
        labeler=bob,
        library=library,
        n_steps=4,
        status=ExecutionStatus.COMPLETE,
        seed=13,
    )
    session.flush()
    f1 = FailureState(
        task="overhand", execution=e2, step=e2.steps[2], state=rope_state(rng), cloud_xyz=cloud(rng), labeler=bob
    )
    f2 = FailureState(
        task="figure_eight", execution=None, step=None, state=rope_state(rng), cloud_xyz=cloud(rng), labeler=alice
    )
    session.add_all([f1, f2])
    session.commit()
    return SampleIds(
        labelers={"alice": alice.id, "bob": bob.id},
        library=library.id,
        executions=[e1.id, e2.id, e3.id],
        failures=[f1.id, f2.id],
    )
