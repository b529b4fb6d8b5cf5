"""Agreement: per task and labeller pair, how often the first steps from the same start state agree.
Thin: ``server.labeling.agreement`` holds the logic (an unknown task is answered 404)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from server.deps import SessionDep
from server.errors import error_responses
from server.labeling.agreement import agreement_summary
from server.schemas.agreement import TaskAgreement

router = APIRouter(tags=["agreement"])


@router.get(
    "/agreement",
    summary="Labellers' agreement on shared start states: same first action, same outcome, per task and pair",
    description="Start states are shared when two labellers' executions start from the same state (`order="
    "agreement` on POST /executions offers them). Tasks without a shared state are left out.",
    response_model=list[TaskAgreement],
    responses=error_responses(404, 422),
)
def get_agreement(
    session: SessionDep,
    task: Annotated[str | None, Query(min_length=1, max_length=64, description="Only this task.")] = None,
) -> list[TaskAgreement]:
    return [TaskAgreement.model_validate(row) for row in agreement_summary(session, task=task)]
