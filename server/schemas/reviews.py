"""Reviews: a second labeller's verdict on a committed step, the review queue and the per-task counts."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from db.models import REVIEW_REASON_MAX
from server.schemas.labeling import CandidatePublic

ReviewStateName = Literal["accepted", "rejected", "unreviewed"]


class ReviewRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    verdict: Literal["accepted", "rejected"]
    reason: str | None = Field(None, max_length=REVIEW_REASON_MAX,
                               description="Why (required for a rejection, optional for an acceptance).")

    @model_validator(mode="after")
    def _rejection_says_why(self) -> ReviewRequest:
        self.reason = self.reason.strip() if self.reason is not None and self.reason.strip() else None
        if self.verdict == "rejected" and self.reason is None:
            raise ValueError("a rejection needs a reason: say what is wrong with the committed action")
        return self


class ReviewPublic(BaseModel):
    reviewer: str
    verdict: Literal["accepted", "rejected"]
    reason: str | None
    created_at: dt.datetime
    updated_at: dt.datetime


class ReviewedStep(BaseModel):
    """A committed step with its review state (accepted: an acceptance and no rejection; rejected: any rejection)."""

    execution_id: int
    step: int
    task: str
    labeler: str | None = Field(description="Who committed the step.")
    action: str
    result_is_knot: bool
    unsure: bool
    committed_at: dt.datetime | None
    review_state: ReviewStateName
    n_accepted: int
    n_rejected: int


class StepReviewDetail(ReviewedStep):
    """What a reviewer sees: the step, its reviews, and the candidates the labeller chose among."""

    goal: str
    reviews: list[ReviewPublic]
    candidates: list[CandidatePublic] = Field(description="Ranked by registration cost (rank 0 first).")


class ReviewCounts(BaseModel):
    task: str
    accepted: int
    rejected: int
    unreviewed: int
