"""Reviews of committed steps (issue 20): a second labeller accepts or rejects a step with a reason.

``review_step`` stores one verdict per (step, reviewer), replacing that reviewer's earlier one; a
labeller never reviews their own step, and only committed steps can be reviewed. ``review_queue`` lists
committed steps with their review state (``db.reviews``), ``review_counts`` counts them per task. The
errors (``server.labeling.errors``) are raised before anything is written.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Select, case, func, literal, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, joinedload

from db.models import Execution, Labeler, ReviewVerdict, Step, StepReview
from db.reviews import ReviewState, review_counts_subquery, state_of
from server.labeling.errors import Conflict, InvalidInput, NotFound
from server.labeling.views import candidate_public, candidates_with_replay, task_info_of

__all__ = ["review_counts", "review_detail", "review_queue", "review_step"]


def _committed_step(session: Session, execution_id: int, step_index: int) -> Step:
    if session.get(Execution, execution_id) is None:
        raise NotFound(f"execution {execution_id} not found")
    step = session.scalar(select(Step).where(Step.execution_id == execution_id, Step.index == step_index)
                          .options(joinedload(Step.labeler), joinedload(Step.execution)))
    if step is None:
        raise NotFound(f"execution {execution_id} has no step {step_index}")
    if step.action is None:
        raise Conflict(f"step {step_index} of execution {execution_id} is not committed: only a committed step "
                       "can be reviewed")
    return step


def review_step(session: Session, execution_id: int, step_index: int, *, reviewer: Labeler, verdict: str,
                reason: str | None) -> dict[str, Any]:
    """Store ``reviewer``'s verdict on the committed step (replacing their earlier one); commits."""
    step = _committed_step(session, execution_id, step_index)
    if step.labeler_id == reviewer.id:
        raise Conflict(f"{reviewer.name} committed step {step_index} of execution {execution_id}: a step is "
                       "reviewed by a second labeller, not by its own")
    review = session.scalar(select(StepReview).where(StepReview.step_id == step.id,
                                                     StepReview.reviewer_id == reviewer.id))
    if review is None:
        review = StepReview(step_id=step.id, reviewer_id=reviewer.id)
        session.add(review)
    review.verdict = ReviewVerdict(verdict)
    review.reason = reason
    try:
        session.commit()
    except IntegrityError:  # the same reviewer's first review of the step, sent twice at once
        session.rollback()
        raise Conflict(f"{reviewer.name}'s review of step {step_index} of execution {execution_id} was stored "
                       "by another request meanwhile; reload and review again") from None
    return review_detail(session, execution_id, step_index)


def _reviews_of(session: Session, step_id: int) -> list[dict[str, Any]]:
    rows = session.execute(select(StepReview, Labeler.name).join(Labeler, StepReview.reviewer_id == Labeler.id)
                           .where(StepReview.step_id == step_id).order_by(StepReview.id)).all()
    return [{"reviewer": name, "verdict": r.verdict.value, "reason": r.reason, "created_at": r.created_at,
             "updated_at": r.updated_at} for r, name in rows]


def _summary(step: Step, reviews: list[dict[str, Any]]) -> dict[str, Any]:
    n_accepted = sum(1 for r in reviews if r["verdict"] == "accepted")
    n_rejected = len(reviews) - n_accepted
    return {"execution_id": step.execution_id, "step": step.index, "task": step.execution.task,
            "labeler": step.labeler.name if step.labeler is not None else None, "action": step.action,
            "result_is_knot": bool(step.result_is_knot), "unsure": step.unsure, "committed_at": step.committed_at,
            "review_state": state_of(n_accepted, n_rejected), "n_accepted": n_accepted, "n_rejected": n_rejected}


def review_detail(session: Session, execution_id: int, step_index: int) -> dict[str, Any]:
    """The committed step, its reviews, and its candidates with their simulated outcomes."""
    step = _committed_step(session, execution_id, step_index)
    info = task_info_of(step.execution)
    reviews = _reviews_of(session, step.id)
    candidates = [candidate_public(c, info.goal, has_replay=r) for c, r in candidates_with_replay(session, step.id)]
    return {**_summary(step, reviews), "goal": info.goal, "reviews": reviews, "candidates": candidates}


def _queue_query(*, task: str | None, state: ReviewState | None, reviewer: Labeler | None) -> Select[Any]:
    counts = review_counts_subquery()
    n_accepted = func.coalesce(counts.c.n_accepted, 0)
    n_rejected = func.coalesce(counts.c.n_rejected, 0)
    state_column = case((n_rejected > 0, literal("rejected")), (n_accepted > 0, literal("accepted")),
                        else_=literal("unreviewed"))
    query = (
        select(Step.execution_id, Step.index, Execution.task, Labeler.name, Step.action, Step.result_is_knot,
               Step.unsure, Step.committed_at, state_column.label("review_state"), n_accepted, n_rejected)
        .join(Execution, Step.execution_id == Execution.id)
        .outerjoin(Labeler, Step.labeler_id == Labeler.id)
        .outerjoin(counts, counts.c.step_id == Step.id)
        .where(Step.action.is_not(None))
    )
    if task is not None:
        query = query.where(Execution.task == task)
    if state is not None:
        query = query.where(state_column == state)
    if reviewer is not None:  # a reviewer's queue: someone else's steps (NULL labeler: nobody's own)
        query = query.where((Step.labeler_id != reviewer.id) | Step.labeler_id.is_(None))
    return query


def review_queue(session: Session, *, task: str | None, state: ReviewState | None, reviewer_name: str | None,
                 limit: int, offset: int) -> dict[str, Any]:
    """Committed steps, oldest commit first (the queue's next step first), with their review state."""
    reviewer = None
    if reviewer_name is not None:
        reviewer = session.scalar(select(Labeler).where(Labeler.name == reviewer_name))
        if reviewer is None:
            raise InvalidInput(f"unknown reviewer {reviewer_name!r}: register the name first with POST /api/labelers")
    query = _queue_query(task=task, state=state, reviewer=reviewer)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = session.execute(query.order_by(Step.committed_at, Step.execution_id, Step.index)
                           .limit(limit).offset(offset)).all()
    keys = ("execution_id", "step", "task", "labeler", "action", "result_is_knot", "unsure", "committed_at",
            "review_state", "n_accepted", "n_rejected")
    items = [{**dict(zip(keys, row, strict=True)), "result_is_knot": bool(row[5])} for row in rows]
    return {"items": items, "total": total, "limit": limit, "offset": offset}


def review_counts(session: Session) -> list[dict[str, Any]]:
    """Accepted, rejected and unreviewed committed steps per task, tasks in name order."""
    inner = _queue_query(task=None, state=None, reviewer=None).subquery()
    task_col, state_col = inner.c.task, inner.c.review_state
    rows = session.execute(select(task_col, state_col, func.count()).group_by(task_col, state_col)).all()
    out: dict[str, dict[str, Any]] = {}
    for task, state, n in rows:
        out.setdefault(task, {"task": task, "accepted": 0, "rejected": 0, "unreviewed": 0})[state] = n
    return [out[task] for task in sorted(out)]
