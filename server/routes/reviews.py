"""Reviews: a second labeller accepts or rejects a committed step with a reason, the review queue, and
the per-task counts. Thin: ``server.labeling.reviews`` holds the logic; its errors are answered as
404 / 409 / 422 (``server.errors``) with nothing stored."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query

from server.deps import LabelerDep, SessionDep
from server.errors import error_responses
from server.labeling import reviews
from server.schemas.common import IdPath, LimitQuery, OffsetQuery, Page, StepPath
from server.schemas.reviews import ReviewCounts, ReviewedStep, ReviewRequest, StepReviewDetail

router = APIRouter(tags=["reviews"])


@router.post(
    "/executions/{execution_id}/steps/{step}/review",
    summary="Accept or reject a committed step (a rejection says why); replaces this reviewer's earlier verdict",
    response_model=StepReviewDetail,
    responses=error_responses(400, 404, 409, 422),
)
def review_step(execution_id: IdPath, step: StepPath, body: ReviewRequest, session: SessionDep,
                labeler: LabelerDep) -> StepReviewDetail:
    return StepReviewDetail.model_validate(reviews.review_step(
        session, execution_id, step, reviewer=labeler, verdict=body.verdict, reason=body.reason))


@router.get(
    "/executions/{execution_id}/steps/{step}/review",
    summary="A committed step as a reviewer sees it: its reviews and its candidates' simulated outcomes",
    response_model=StepReviewDetail,
    responses=error_responses(404, 409),
)
def get_step_review(execution_id: IdPath, step: StepPath, session: SessionDep) -> StepReviewDetail:
    return StepReviewDetail.model_validate(reviews.review_detail(session, execution_id, step))


@router.get(
    "/reviews",
    summary="Committed steps with their review state, oldest commit first (a reviewer's queue)",
    response_model=Page[ReviewedStep],
    responses=error_responses(422),
)
def list_reviews(
    session: SessionDep,
    task: Annotated[str | None, Query(max_length=64, description="Only this task.")] = None,
    status: Annotated[Literal["unreviewed", "accepted", "rejected"] | None,
                      Query(description="Only steps in this review state.")] = None,
    reviewer: Annotated[str | None, Query(max_length=64, description="Leave out this labeller's own steps.")] = None,
    limit: LimitQuery = 50,
    offset: OffsetQuery = 0,
) -> Page[ReviewedStep]:
    page = reviews.review_queue(session, task=task, state=status, reviewer_name=reviewer, limit=limit, offset=offset)
    return Page[ReviewedStep].model_validate(page)


@router.get("/reviews/counts", summary="Accepted, rejected and unreviewed committed steps per task",
            response_model=list[ReviewCounts])
def review_counts(session: SessionDep) -> list[ReviewCounts]:
    return [ReviewCounts.model_validate(row) for row in reviews.review_counts(session)]
