"""Export the labels to HDF5 in the original layout, plus knotlab's richer fields.

File layout (``FORMAT_VERSION`` 1)::

    /                      attrs: format="knotlab-labels", format_version, created (ISO 8601 UTC),
                                  task_filter ("" = all tasks), n_executions, n_steps, n_failures,
                                  library_sha256 (only when every exported execution used one library)
    /{execution}-{step:02d}   one group per committed step, in (execution, step) order
        cloud_xyz   (n, 3)  observed cloud of the state                         [original]
        action      str     committed segment name                              [original]
        knot        int     1 if executing the action tied the knot, else 0     [original]
        pred        str     group name of the previous step, "" for the first   [original]
        rope_state  array   the simulator state the cloud was observed from
        candidates/ segment (str), rank, registration_cost, sim_status (str), knot_type (str,
                    "" = unknown), n_crossings (-1 = unknown), failure_cause (str)
        attrs: execution_id, step, task, seed (-1 = none), labeler, committed_at, source,
               execution_status, library, unsure, review ("accepted", "rejected", "" = unreviewed)
    /f{k}                  failure states, k = 0, 1, ... in id order
        cloud_xyz (n, 3), rope_state
        attrs: failure_id, task, execution_id (-1 = none), step (-1 = none), labeler, created_at

Strings are variable-length UTF-8: read them with ``dataset.asstr()[()]``. The file is written
next to its destination and renamed into place, so a crash never leaves a half-written export.

The format itself lives in ``core.learning.labels`` (one writer for app exports and CLI-made oracle labels);
this module only turns database rows into ``core.learning.labels`` objects.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, joinedload, selectinload

from core.learning.labels import (
    FORMAT,
    FORMAT_VERSION,
    CandidateRecord,
    FailureRecord,
    LabelledRun,
    LabelledStep,
    LabelSet,
    write_labels,
)
from core.learning.labels import step_group_name as step_group_name
from db.models import Candidate, Execution, ExecutionStatus, FailureState, Library, Step
from db.reviews import ReviewFilter, ReviewState, keeps, review_states

__all__ = ["FORMAT", "FORMAT_VERSION", "LabelExportSummary", "export_labels", "label_set_from_db", "step_group_name"]


@dataclass(frozen=True)
class LabelExportSummary:
    path: Path
    n_executions: int
    n_steps: int
    n_failures: int


def _iso(value: dt.datetime | None) -> str:
    return value.isoformat() if value is not None else ""


def _candidate(c: Candidate) -> CandidateRecord:
    return CandidateRecord(segment=c.segment_name, rank=c.rank, registration_cost=c.registration_cost,
                           sim_status=c.sim_status.value, knot_type=c.knot_type or "",
                           n_crossings=-1 if c.n_crossings is None else c.n_crossings,
                           failure_cause=c.failure_cause or "",
                           pull_verdict="" if c.pull_verdict is None else json.dumps(c.pull_verdict, sort_keys=True))


_REVIEW_ATTR: dict[ReviewState, str] = {"accepted": "accepted", "rejected": "rejected", "unreviewed": ""}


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


def _reviewed_prefix(rows: list[Step], states: dict[int, ReviewState], reviewed: ReviewFilter) -> list[Step]:
    """The steps of one execution up to (not including) the first one ``reviewed`` excludes."""
    kept = []
    for step in rows:
        if not keeps(reviewed, states.get(step.id, "unreviewed")):
            break
        kept.append(step)
    return kept


def label_set_from_db(session: Session, *, task: str | None = None, include_incomplete: bool = True,
                      reviewed: ReviewFilter = "all") -> LabelSet:
    """Every committed step (of ``task``, or all tasks) and the failure states as ``core.learning.labels`` objects.

    ``reviewed`` (``db.reviews``): "all" steps, only "accepted" ones, or all but the rejected ones
    ("not_rejected"). An execution is cut at its first excluded step, keeping the prefix before it:
    the Bellman chain links consecutive steps, so a chain with a hole would equate the Q-values of
    states that are not one action apart. A cut run's last kept step did not tie the knot, so it no
    longer reaches the goal (``LabelledRun.reached_goal`` False: chain equalities only), whatever
    its ``status``; an execution whose first step is excluded is left out.
    """
    steps = _labelled_steps(session, task=task, include_incomplete=include_incomplete)
    states = review_states(session, (s.id for s in steps))
    failure_query = select(FailureState).options(joinedload(FailureState.labeler)).order_by(FailureState.id)
    if task is not None:
        failure_query = failure_query.where(FailureState.task == task)
    failure_rows = list(session.scalars(failure_query))
    step_ids = {f.step_id for f in failure_rows if f.step_id is not None}
    # Only the index is needed: do not load the steps' array blobs.
    step_index = dict(session.execute(select(Step.id, Step.index).where(Step.id.in_(step_ids))).all())

    by_execution: dict[int, list[Step]] = {}
    for step in steps:
        by_execution.setdefault(step.execution_id, []).append(step)
    runs = []
    for execution_id, all_rows in by_execution.items():
        rows = _reviewed_prefix(all_rows, states, reviewed)
        if not rows:
            continue
        execution = rows[0].execution
        runs.append(LabelledRun(
            execution_id=execution_id, task=execution.task, seed=execution.seed,
            steps=tuple(LabelledStep(state_l13=s.state, cloud_n3=s.cloud_xyz, action=s.action or "",
                                     knot_after=bool(s.result_is_knot),
                                     candidates=tuple(_candidate(c) for c in s.candidates),
                                     labeler=s.labeler.name if s.labeler is not None else "",
                                     committed_at=_iso(s.committed_at), index=s.index, unsure=s.unsure,
                                     review=_REVIEW_ATTR[states.get(s.id, "unreviewed")])
                  for s in rows),
            source="human" if execution.source.value == "human" else "oracle",
            status=execution.status.value,
            library=execution.library.name if execution.library is not None else ""))
    # Failures stay unattached so that they are written as f0, f1, ... in id order.
    failures = tuple(
        FailureRecord(state_l13=f.state, cloud_n3=f.cloud_xyz, task=f.task, execution_id=f.execution_id,
                      step=step_index.get(f.step_id, -1) if f.step_id is not None else None,
                      failure_id=f.id, labeler=f.labeler.name if f.labeler is not None else "",
                      created_at=_iso(f.created_at))
        for f in failure_rows)
    return LabelSet(tuple(runs), failures, task or "")


def export_labels(
    session: Session,
    out_path: str | os.PathLike[str],
    *,
    task: str | None = None,
    include_incomplete: bool = True,
    reviewed: ReviewFilter = "all",
) -> LabelExportSummary:
    """Write every committed step (of ``task``, or all tasks) and the failure states to ``out_path``.

    ``include_incomplete=False`` keeps only executions that ended in the knot; by default steps
    of in-progress, failed and abandoned executions are exported too (each step is still an
    expert's choice) and ``execution_status`` tells them apart. ``reviewed``: as ``label_set_from_db``.
    """
    label_set = label_set_from_db(session, task=task, include_incomplete=include_incomplete, reviewed=reviewed)
    # labels name segments and a rebuilt library reuses the names: `knotlab train` checks this attribute
    libraries = set(session.scalars(select(Library.sha256).join(Execution, Execution.library_id == Library.id)
                                    .where(Execution.id.in_([r.execution_id for r in label_set.runs]))))
    path = write_labels(label_set, out_path, attrs={"library_sha256": libraries.pop()} if len(libraries) == 1 else None)
    return LabelExportSummary(path=path, n_executions=sum(1 for r in label_set.runs if r.steps),
                              n_steps=label_set.n_steps, n_failures=len(label_set.all_failures))
