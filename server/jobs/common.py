"""What the learning job kinds share: ``JobError``, the library a job works with, a stored model's QModel,
the oracle's labeler name."""

from __future__ import annotations

from sqlalchemy.orm import Session

from db.models import TrainedModel
from server.labeling.libraries import LibraryUnavailable, LoadedLibrary, library_by_id, resolve_library

ORACLE_LABELER = "oracle"  # the labeler of the auto_label job's executions


class JobError(Exception):
    """A job cannot run with these parameters on this data (the job fails with this message)."""


def job_library(session: Session, task: str, row_id: int | None = None) -> LoadedLibrary:
    """The library of ``libraries`` row ``row_id`` if its file is there, else the task's
    (``server.labeling.libraries.resolve_library``); ``JobError`` if there is none."""
    try:
        return library_by_id(session, task, row_id) if row_id is not None else resolve_library(session, task)
    except LibraryUnavailable as error:
        raise JobError(str(error)) from None


def trained_model(session: Session, model_id: int, *, task: str, role: str = "model") -> TrainedModel:
    """Trained model ``model_id``, checked to be one of ``task`` (``role`` names it in the messages)."""
    row = session.get(TrainedModel, model_id)
    if row is None:
        raise JobError(f"{role} {model_id} not found")
    if row.task != task:
        raise JobError(f"{role} {model_id} was trained for {row.task}, not {task}")
    return row


def qmodel_json(row: TrainedModel) -> str:
    """The ``core.learning.qmodel.QModel`` JSON a trained model's row stores."""
    from core.learning.qmodel import QModel

    qmodel = row.parameters.get("qmodel") if isinstance(row.parameters, dict) else None
    if qmodel is None:
        raise JobError(f"model {row.id} stores no QModel (parameters['qmodel']); retrain it")
    return QModel.from_dict(qmodel).to_json()


__all__ = ["ORACLE_LABELER", "JobError", "job_library", "qmodel_json", "trained_model"]
