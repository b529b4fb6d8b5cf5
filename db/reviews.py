"""A committed step's review state, from its ``step_reviews`` rows (one per reviewer).

rejected: any reviewer rejected it; accepted: at least one acceptance and no rejection; unreviewed:
no review. One rejection outweighs any number of acceptances: a label someone doubts with a reason
stays out of an ``accepted`` or ``not_rejected`` export until the rejection is changed.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

from sqlalchemy import Subquery, case, func, select
from sqlalchemy.orm import Session

from db.models import ReviewVerdict, StepReview

ReviewState = Literal["accepted", "rejected", "unreviewed"]
ReviewFilter = Literal["all", "accepted", "not_rejected"]
REVIEW_FILTERS: tuple[ReviewFilter, ...] = ("all", "accepted", "not_rejected")

__all__ = ["REVIEW_FILTERS", "ReviewFilter", "ReviewState", "keeps", "review_counts_subquery", "review_states"]


def review_counts_subquery() -> Subquery:
    """step_id, n_accepted, n_rejected of every reviewed step (outer-join it; no row = unreviewed)."""
    return (
        select(
            StepReview.step_id.label("step_id"),
            func.sum(case((StepReview.verdict == ReviewVerdict.ACCEPTED, 1), else_=0)).label("n_accepted"),
            func.sum(case((StepReview.verdict == ReviewVerdict.REJECTED, 1), else_=0)).label("n_rejected"),
        )
        .group_by(StepReview.step_id)
        .subquery("review_counts")
    )


def state_of(n_accepted: int | None, n_rejected: int | None) -> ReviewState:
    if n_rejected:
        return "rejected"
    return "accepted" if n_accepted else "unreviewed"


def review_states(session: Session, step_ids: Iterable[int]) -> dict[int, ReviewState]:
    """The review state of each reviewed step among ``step_ids`` (absent: unreviewed)."""
    wanted = set(step_ids)
    # All reviewed steps in one query (no IN list, which SQLite bounds): reviews are far fewer than steps.
    rows = session.execute(select(review_counts_subquery())).all()
    return {step_id: state_of(n_accepted, n_rejected) for step_id, n_accepted, n_rejected in rows
            if step_id in wanted}


def keeps(which: ReviewFilter, state: ReviewState) -> bool:
    """Does the export / training filter ``which`` keep a step in review ``state``?"""
    if which == "accepted":
        return state == "accepted"
    if which == "not_rejected":
        return state != "rejected"
    return True
