"""Automatic retraining: after every N completed executions of a task, train and evaluate.

Call ``on_execution_completed`` after the transaction that completed an execution has been
committed (labeling API, auto_label job). When the number of complete executions of that task
reaches a new multiple of N, it enqueues a ``train`` job and an ``evaluate`` job that waits for
it. Each milestone is enqueued at most once (``Job.trigger`` is unique), also when several
executions complete at the same time; a milestone missed by a crash is caught up by the next
completion.

Contract with the job kinds (registered by the learning code):
    train    accepts params ``{"task": <task>}`` (everything else defaulted) and returns a result
             with ``"model_id"``;
    evaluate accepts ``{"task": <task>, "model_from_job_id": <train job id>}`` and evaluates the
             model that job produced.
Until both kinds are registered the hook does nothing (and says so in the log).
"""

from __future__ import annotations

import logging

from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from db.models import Execution, ExecutionStatus, Job
from server.jobs.registry import UnknownJobKind
from server.jobs.service import enqueue_job

log = logging.getLogger(__name__)


def retrain_trigger(task: str, n_complete: int, kind: str) -> str:
    return f"retrain:{task}:{n_complete}:{kind}"


def on_execution_completed(
    session_factory: sessionmaker[Session],
    *,
    task: str,
    every_n: int,
    train_kind: str = "train",
    evaluate_kind: str = "evaluate",
) -> list[int]:
    """Enqueue train + evaluate if ``task`` just reached a multiple of ``every_n`` complete
    executions (0 = off). Returns the new job ids (empty if nothing was due or already queued)."""
    if every_n <= 0:
        return []
    with session_factory() as session:
        n_complete = (
            session.scalar(
                select(func.count())
                .select_from(Execution)
                .where(Execution.task == task, Execution.status == ExecutionStatus.COMPLETE)
            )
            or 0
        )
        milestone = (n_complete // every_n) * every_n
        if milestone == 0:
            return []
        train_trigger = retrain_trigger(task, milestone, train_kind)
        if session.scalar(select(Job.id).where(Job.trigger == train_trigger)) is not None:
            return []
        try:
            train = enqueue_job(session, kind=train_kind, params={"task": task}, trigger=train_trigger)
            evaluate = enqueue_job(
                session,
                kind=evaluate_kind,
                params={"task": task, "model_from_job_id": train.id},
                after_job_id=train.id,
                trigger=retrain_trigger(task, milestone, evaluate_kind),
            )
            session.commit()
        except UnknownJobKind as error:
            log.warning("automatic retraining is on but %s; nothing enqueued", error)
            return []
        except ValidationError as error:
            log.error("automatic retraining: the %s/%s kinds refuse their params: %s", train_kind, evaluate_kind, error)
            return []
        except IntegrityError:
            session.rollback()  # another completion enqueued this milestone first
            return []
    log.info(
        "%d complete %s executions: enqueued jobs %d (train) and %d (evaluate)", n_complete, task, train.id, evaluate.id
    )
    return [train.id, evaluate.id]
