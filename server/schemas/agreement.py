"""Schemas of the agreement summary (``GET /agreement``): how often two labellers of the same start
state chose the same first action, or reached the same outcome."""

from __future__ import annotations

from pydantic import BaseModel, Field


class _Rates(BaseModel):
    n_same_action: int = Field(description="Comparisons whose first committed actions are the same segment.")
    n_outcomes_compared: int = Field(description="Comparisons where both committed candidates' outcomes are stored "
                                     "(a step not labelled in the app may have no candidate rows).")
    n_same_outcome: int = Field(description="Comparisons whose committed candidates' outcomes agree: goal tied or "
                                "not, loose knot type, crossings.")
    same_action_rate: float | None = Field(description="n_same_action over the comparisons (null: none).")
    same_outcome_rate: float | None = Field(description="n_same_outcome over n_outcomes_compared (null: none).")


class PairAgreement(_Rates):
    labeler_a: str = Field(description="The pair's names in order (labeler_a < labeler_b).")
    labeler_b: str
    n_shared_states: int = Field(description="Start states both committed a first step from.")


class TaskAgreement(_Rates):
    task: str
    n_shared_states: int = Field(description="Start states of the task with first steps of two labellers or more.")
    n_comparisons: int = Field(description="Labeller pairs summed over the shared states.")
    pairs: list[PairAgreement]
