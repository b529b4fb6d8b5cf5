"""Export the labels to HDF5 in the original layout, plus knotlab's richer fields.

File layout (``FORMAT_VERSION`` 1)::

    /                      attrs: format="knotlab-labels", format_version, created (ISO 8601 UTC),
                                  task_filter ("" = all tasks), n_executions, n_steps, n_failures
    /{execution}-{step:02d}   one group per committed step, in (execution, step) order
        cloud_xyz   (n, 3)  observed cloud of the state                         [original]
        action      str     committed segment name                              [original]
        knot        int     1 if executing the action tied the knot, else 0     [original]
        pred        str     group name of the previous step, "" for the first   [original]
        rope_state  array   the simulator state the cloud was observed from
        candidates/ segment (str), rank, registration_cost, sim_status (str), knot_type (str,
                    "" = unknown), n_crossings (-1 = unknown), failure_cause (str)
        attrs: execution_id, step, task, seed (-1 = none), labeler, committed_at, source,
               execution_status, library
    /f{k}                  failure states, k = 0, 1, ... in id order
        cloud_xyz (n, 3), rope_state
        attrs: failure_id, task, execution_id (-1 = none), step (-1 = none), labeler, created_at

Strings are variable-length UTF-8: read them with ``dataset.asstr()[()]``. The file is written
next to its destination and renamed into place, so a crash never leaves a half-written export.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, joinedload, selectinload

from db.models import Candidate, Execution, ExecutionStatus, FailureState, Step

FORMAT = "knotlab-labels"
FORMAT_VERSION = 1

_STR = h5py.string_dtype(encoding="utf-8")


@dataclass(frozen=True)
class LabelExportSummary:
    path: Path
    n_executions: int
    n_steps: int
    n_failures: int


def step_group_name(execution_id: int, step_index: int) -> str:
    return f"{execution_id}-{step_index:02d}"


def _iso(value: dt.datetime | None) -> str:
    return value.isoformat() if value is not None else ""


def _write_candidates(group: h5py.Group, candidates: Sequence[Candidate]) -> None:
    sub = group.create_group("candidates")
    sub.create_dataset("segment", data=np.array([c.segment_name for c in candidates], dtype=object), dtype=_STR)
    sub.create_dataset("rank", data=np.array([c.rank for c in candidates], dtype=np.int64))
    sub.create_dataset("registration_cost", data=np.array([c.registration_cost for c in candidates], dtype=np.float64))
    sub.create_dataset("sim_status", data=np.array([c.sim_status.value for c in candidates], dtype=object), dtype=_STR)
    sub.create_dataset("knot_type", data=np.array([c.knot_type or "" for c in candidates], dtype=object), dtype=_STR)
    sub.create_dataset(
        "n_crossings",
        data=np.array([-1 if c.n_crossings is None else c.n_crossings for c in candidates], dtype=np.int64),
    )
    sub.create_dataset(
        "failure_cause", data=np.array([c.failure_cause or "" for c in candidates], dtype=object), dtype=_STR
    )


def _labelled_steps(session: Session, *, task: str | None, include_incomplete: bool) -> list[Step]:
    query = (
        select(Step)
        .join(Step.execution)
        .where(Step.action.is_not(None))
        .options(
            joinedload(Step.execution).joinedload(Execution.library),
            joinedload(Step.labeler),
            selectinload(Step.candidates),
        )
        .order_by(Step.execution_id, Step.index)
    )
    if task is not None:
        query = query.where(Execution.task == task)
    if not include_incomplete:
        query = query.where(Execution.status == ExecutionStatus.COMPLETE)
    return list(session.scalars(query).unique())


def export_labels(
    session: Session,
    out_path: str | os.PathLike[str],
    *,
    task: str | None = None,
    include_incomplete: bool = True,
) -> LabelExportSummary:
    """Write every committed step (of ``task``, or all tasks) and the failure states to ``out_path``.

    ``include_incomplete=False`` keeps only executions that ended in the knot; by default steps
    of in-progress, failed and abandoned executions are exported too (each step is still an
    expert's choice) and ``execution_status`` tells them apart.
    """
    out_path = Path(out_path)
    steps = _labelled_steps(session, task=task, include_incomplete=include_incomplete)
    failure_query = select(FailureState).options(joinedload(FailureState.labeler)).order_by(FailureState.id)
    if task is not None:
        failure_query = failure_query.where(FailureState.task == task)
    failures = list(session.scalars(failure_query))
    step_ids = {f.step_id for f in failures if f.step_id is not None}
    # Only the index is needed: do not load the steps' array blobs.
    step_index = dict(session.execute(select(Step.id, Step.index).where(Step.id.in_(step_ids))).all())

    tmp_path = out_path.with_name(f".{out_path.name}.{os.getpid()}.tmp")
    try:
        with h5py.File(tmp_path, "w") as h5:
            h5.attrs["format"] = FORMAT
            h5.attrs["format_version"] = FORMAT_VERSION
            h5.attrs["created"] = dt.datetime.now(dt.UTC).isoformat()
            h5.attrs["task_filter"] = task or ""
            previous: dict[int, str] = {}  # execution id -> group name of its last written step
            for step in steps:
                execution = step.execution
                name = step_group_name(execution.id, step.index)
                group = h5.create_group(name)
                group.create_dataset("cloud_xyz", data=step.cloud_xyz)
                group["action"] = step.action
                group["knot"] = int(bool(step.result_is_knot))
                group["pred"] = previous.get(execution.id, "")
                group.create_dataset("rope_state", data=step.state)
                _write_candidates(group, step.candidates)
                group.attrs["execution_id"] = execution.id
                group.attrs["step"] = step.index
                group.attrs["task"] = execution.task
                group.attrs["seed"] = -1 if execution.seed is None else execution.seed
                group.attrs["labeler"] = step.labeler.name if step.labeler is not None else ""
                group.attrs["committed_at"] = _iso(step.committed_at)
                group.attrs["source"] = execution.source.value
                group.attrs["execution_status"] = execution.status.value
                group.attrs["library"] = execution.library.name if execution.library is not None else ""
                previous[execution.id] = name
            for k, failure in enumerate(failures):
                group = h5.create_group(f"f{k}")
                group.create_dataset("cloud_xyz", data=failure.cloud_xyz)
                group.create_dataset("rope_state", data=failure.state)
                group.attrs["failure_id"] = failure.id
                group.attrs["task"] = failure.task
                group.attrs["execution_id"] = -1 if failure.execution_id is None else failure.execution_id
                group.attrs["step"] = step_index.get(failure.step_id, -1) if failure.step_id is not None else -1
                group.attrs["labeler"] = failure.labeler.name if failure.labeler is not None else ""
                group.attrs["created_at"] = _iso(failure.created_at)
            n_executions = len({step.execution_id for step in steps})
            h5.attrs["n_executions"] = n_executions
            h5.attrs["n_steps"] = len(steps)
            h5.attrs["n_failures"] = len(failures)
        os.replace(tmp_path, out_path)
    finally:
        tmp_path.unlink(missing_ok=True)
    return LabelExportSummary(path=out_path, n_executions=n_executions, n_steps=len(steps), n_failures=len(failures))
