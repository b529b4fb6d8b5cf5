from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, Field

from db.models import TrainedModel


def _n_executions(snapshot: Any) -> int | None:
    ids = snapshot.get("execution_ids") if isinstance(snapshot, dict) else None
    return len(ids) if isinstance(ids, list) else None


class TrainedModelSummary(BaseModel):
    id: int
    name: str | None
    task: str
    feature_set: str
    C: float
    D: float
    n_weights: int
    n_labelled_steps: int
    n_labelled_executions: int | None = Field(
        default=None, description="Executions in the training set (label_snapshot's execution_ids; null: not recorded)."
    )
    library: str | None
    job_id: int | None
    created_at: dt.datetime

    @classmethod
    def from_row(cls, model: TrainedModel) -> TrainedModelSummary:
        return cls(
            id=model.id,
            name=model.name,
            task=model.task,
            feature_set=model.feature_set,
            C=model.C,
            D=model.D,
            n_weights=int(model.weights.size),
            n_labelled_steps=model.n_labelled_steps,
            n_labelled_executions=_n_executions(model.label_snapshot),
            library=model.library.name if model.library is not None else None,
            job_id=model.job_id,
            created_at=model.created_at,
        )


class TrainedModelPublic(TrainedModelSummary):
    weights: list[float]
    parameters: dict[str, Any]
    label_snapshot: dict[str, Any]
    provenance: dict[str, Any]

    @classmethod
    def from_row(cls, model: TrainedModel) -> TrainedModelPublic:
        return cls(
            **TrainedModelSummary.from_row(model).model_dump(),
            weights=[float(w) for w in model.weights.ravel()],
            parameters=model.parameters,
            label_snapshot=model.label_snapshot,
            provenance=model.provenance,
        )
