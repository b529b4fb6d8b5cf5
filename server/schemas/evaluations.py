from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field

from server.schemas.common import ORMModel


class EvaluationEpisodePublic(ORMModel):
    index: int
    success: bool
    n_actions: int
    knot_type: str | None
    failure_cause: str | None
    wall_time_seconds: float | None


class EvaluationRunSummary(ORMModel):
    id: int
    policy: str
    policy_params: dict[str, Any]
    task: str
    state_set: str
    model_id: int | None
    n_episodes: int
    n_success: int
    success_rate: float
    wilson_low: float = Field(description="Lower end of the 95% Wilson interval of the success rate.")
    wilson_high: float
    mean_actions: float | None
    wall_time_seconds: float | None
    job_id: int | None
    created_at: dt.datetime


class EvaluationRunPublic(EvaluationRunSummary):
    episodes: list[EvaluationEpisodePublic]
