"""The ``train`` job: MMQE on the labelled (complete) executions of a task in the database, stored as a
``trained_models`` row (in one transaction). It trains against the library most of its labels were
made against (features are per library segment) and leaves out executions using other segments.
"""

from __future__ import annotations

import logging
import platform
import socket
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import Execution, TrainedModel
from server.jobs.common import ORACLE_LABELER, JobError, job_library
from server.jobs.params import TrainParams
from server.jobs.progress import ProgressReporter

if TYPE_CHECKING:
    from core.learning.labels import LabelSet

log = logging.getLogger(__name__)


def _provenance() -> dict[str, Any]:
    from core.benchmark.tasks import git_revision

    return {"git_revision": git_revision(), "host": socket.gethostname(), "python": platform.python_version(),
            "numpy": np.__version__}


def _source_of_failures(session: Session, labels: LabelSet) -> dict[int, str]:
    """failure_id -> "human" / "oracle" (the source of its execution, else its labeler)."""
    execution_ids = {f.execution_id for f in labels.failures if f.execution_id is not None}
    sources = dict(session.execute(select(Execution.id, Execution.source).where(Execution.id.in_(execution_ids))).all())
    out = {}
    for f in labels.failures:
        source = sources.get(f.execution_id) if f.execution_id is not None else None
        if source is not None:
            out[f.failure_id] = str(source.value)
        else:
            out[f.failure_id] = "oracle" if f.labeler == ORACLE_LABELER else "human"
    return out


def train(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Fits MMQE on the labelled (complete) executions of a task and stores the model."""
    from core.learning.labels import LabelSet
    from core.learning.training import TrainConfig, subsets, train_model
    from db.export import label_set_from_db

    p = TrainParams.model_validate(params)
    progress(0.0, "reading the labels")
    with progress.session_factory() as session:
        labels = label_set_from_db(session, task=p.task, include_incomplete=False, reviewed=p.reviewed)
        failure_source = _source_of_failures(session, labels)
        runs = [r for r in labels.runs if r.steps and (p.source == "all" or r.source == p.source)]
        failures = tuple(f for f in labels.failures if p.source == "all" or failure_source[f.failure_id] == p.source)
        if not runs:
            which = "" if p.source == "all" else f"{p.source}-labelled "
            kept = "" if p.reviewed == "all" else f" with {p.reviewed.replace('_', ' ')} first steps"
            raise JobError(f"no complete {which}{p.task} executions{kept} to train on: label some first")
        # The library most of these labels were made against (features are per library segment).
        library_ids = dict(session.execute(
            select(Execution.id, Execution.library_id).where(Execution.id.in_([r.execution_id for r in runs]))).all())
        counts: dict[int, int] = {}
        for r in runs:
            library_id = library_ids.get(r.execution_id)
            if library_id is not None:
                counts[library_id] = counts.get(library_id, 0) + 1
        best = max(counts, key=lambda i: (counts[i], i)) if counts else None
        lib = job_library(session, p.task, best)
    names = set(lib.library.names)
    usable = [r for r in runs if all(s.action in names for s in r.steps)]
    skipped = [r.execution_id for r in runs if r not in usable]
    if not usable:
        raise JobError(f"none of the {len(runs)} labelled executions uses only segments of the library {lib.name}")
    if skipped:
        log.warning("train: %d executions use segments not in %s and are left out: %s", len(skipped), lib.name, skipped)
    subset = None
    if p.subset_size is not None:
        subset = subsets(len(usable), p.subset_size, n_subsets=1, seed=p.subset_seed)[0]
        usable = [usable[i] for i in subset]
    label_set = LabelSet(tuple(usable), failures, p.task)
    config = TrainConfig(feature_set=p.features, C=p.C, D=p.D, n_landmarks=p.n_landmarks,
                         landmark_seed=p.landmark_seed)
    n_states = label_set.n_steps + len(label_set.all_failures)

    def featurised(done: int, total: int) -> None:
        message = f"features of {done}/{total} states" if done < total else "solving the MMQE quadratic program"
        progress(0.9 * done / max(total, 1), message)

    progress(0.0, f"features of 0/{n_states} states")
    model = train_model(lib.library, label_set, config, task=p.task, progress=featurised,
                        provenance={"library": lib.name, "job_id": progress.job_id})
    progress(0.95, "storing the model")
    fit = model.provenance["fit"]
    execution_ids = [r.execution_id for r in usable]
    failure_ids = [f.failure_id for f in failures]
    suffix = f"_n{p.subset_size}_s{p.subset_seed}" if p.subset_size is not None else ""
    reviewed = "" if p.reviewed == "all" else f", {p.reviewed}"
    name = f"{p.task} {p.features} C={p.C:g} D={p.D:g}{suffix} ({p.source}{reviewed})"
    with progress.session_factory() as session:
        row = TrainedModel(
            name=name[:128], task=p.task, feature_set=p.features, C=p.C, D=p.D,
            weights=np.asarray(model.weights_m, np.float64),
            parameters={"train_params": p.model_dump(mode="json"), "qmodel": model.to_dict()},
            label_snapshot={"execution_ids": execution_ids, "failure_state_ids": failure_ids, "source": p.source,
                            "reviewed": p.reviewed, "n_steps_per_execution": [len(r.steps) for r in usable],
                            "subset": subset, "skipped_execution_ids": skipped},
            n_labelled_steps=label_set.n_steps, library_id=lib.row_id, job_id=progress.job_id,
            provenance=_provenance(),
        )
        session.add(row)
        session.commit()
        model_id = row.id
    progress(1.0, f"model {model_id}: {len(usable)} executions, {label_set.n_steps} states, {fit['status']}")
    return {
        "model_id": model_id,
        "n_executions": len(usable),
        "n_states": label_set.n_steps,
        "n_failure_states": len(label_set.all_failures),
        "skipped_execution_ids": skipped,
        "library": lib.name,
        "fit": {k: fit[k] for k in ("status", "objective", "norm_w_sq", "sum_xi", "n_states_with_slack", "sum_abs_nu",
                                    "sum_zeta", "solve_time_s", "wall_time_s") if k in fit},
    }


__all__ = ["train"]
