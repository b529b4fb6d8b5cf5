"""Job kinds for the server tests (registered when imported; the server imports this module via
``extra_job_modules`` / ``KNOTLAB_EXTRA_JOB_MODULES=tests.server.job_kinds``)."""

from __future__ import annotations

import time
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from db.models import Job
from server.jobs import ProgressReporter, register_job_kind


class SumParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    numbers: list[float] = Field(min_length=1, max_length=1000)
    step_seconds: float = Field(0.0, ge=0.0, le=5.0)
    fail_at: int | None = Field(None, ge=0, description="Raise ValueError before adding this item.")


def sum_numbers(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Adds numbers one at a time, reporting progress after each."""
    numbers = params["numbers"]
    total = 0.0
    for i, x in enumerate(numbers):
        if params["fail_at"] == i:
            raise ValueError(f"asked to fail at item {i}")
        time.sleep(params["step_seconds"])
        total += x
        progress((i + 1) / len(numbers), f"added {i + 1} of {len(numbers)}")
    return {"sum": total, "n": len(numbers)}


class SleepParams(BaseModel):
    seconds: float = Field(ge=0.0, le=60.0)


def sleep_silently(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Sleeps without ever reporting progress (so it cannot notice a cancellation)."""
    time.sleep(params["seconds"])
    return {"slept": params["seconds"]}


class TrainParams(BaseModel):
    task: str
    seconds: float = 0.2


def fake_train(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    time.sleep(params["seconds"])
    return {"model_id": 1000 + progress.job_id, "task": params["task"]}


class EvaluateParams(BaseModel):
    task: str
    model_from_job_id: int


def fake_evaluate(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    with progress.session_factory() as session:
        train = session.get_one(Job, params["model_from_job_id"])
        assert train.result is not None, "the evaluate job ran before its train job finished"
        return {"evaluated_model": train.result["model_id"], "train_finished_at": train.finished_at.isoformat()}


register_job_kind("test_sum", sum_numbers, SumParams)
register_job_kind("test_sleep", sleep_silently, SleepParams)
register_job_kind("test_train", fake_train, TrainParams, description="stands in for train")
register_job_kind("test_evaluate", fake_evaluate, EvaluateParams, description="stands in for evaluate")
