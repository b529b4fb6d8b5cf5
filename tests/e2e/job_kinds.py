"""A stand-in ``train`` kind for the browser tests (``KNOTLAB_EXTRA_JOB_MODULES=tests.e2e.job_kinds``):
it reports progress for a few seconds, then writes a trained model and an evaluation run of it, as
the real train + evaluate kinds do, so the dashboard can show progress and then the result."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from db.models import EvaluationRun, TrainedModel
from server.jobs import ProgressReporter, register_job_kind


class E2ETrainParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: str = Field("overhand", description="Task to train on.")
    C: float = Field(100.0, gt=0, description="Slack penalty.")
    seconds: float = Field(2.0, ge=0.0, le=30.0, description="How long the fake training takes.")


def e2e_train(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Pretends to train MMQE: progress in ten steps, then a model and its evaluation."""
    n = 10
    for i in range(n):
        time.sleep(params["seconds"] / n)
        progress((i + 1) / n, f"iteration {i + 1} of {n}", force=True)
    with progress.session_factory() as session:
        model = TrainedModel(
            name=f"e2e-{progress.job_id}",
            task=params["task"],
            feature_set="bias+regcost",
            C=params["C"],
            D=1.0,
            weights=np.linspace(-1.0, 1.0, 7),
            parameters={"C": params["C"]},
            label_snapshot={"n_executions": 3},
            n_labelled_steps=9,
            job_id=progress.job_id,
        )
        run = EvaluationRun(
            policy="mmqe",
            task=params["task"],
            state_set="evaluation",
            model=model,
            n_episodes=20,
            n_success=14,
            success_rate=0.7,
            wilson_low=0.48,
            wilson_high=0.85,
            mean_actions=3.2,
            job_id=progress.job_id,
        )
        session.add(run)
        session.commit()
        return {"model_id": model.id, "success_rate": 0.7}


register_job_kind("e2e_train", e2e_train, E2ETrainParams, description="stand-in for train (browser tests)")
