"""Q-values of the newest trained model for the candidates of a labeling step.

The labeling page shows them next to each candidate and marks the model's pick, so the expert sees
where the model disagrees. A model scores a step only if it was trained on the library the
execution labels against. Extractors are built once per model, scores once per step.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from core.benchmark.evaluate import extractor_for_model
from core.learning.features import FeatureExtractor
from core.learning.qmodel import QModel
from db.models import TrainedModel
from server.labeling.libraries import LoadedLibrary


@dataclass(frozen=True)
class StepScores:
    model_id: int
    q_by_segment: dict[str, float]
    pick: str  # the segment with the highest Q (ties: library order)


def q_margin(q_a: np.ndarray) -> float:
    """How sure the model is at a state: Q of its pick minus Q of the runner-up (0: a tie)."""
    if len(q_a) < 2:
        return 0.0
    top_two = np.partition(np.asarray(q_a, np.float64), -2)[-2:]
    return float(top_two[1] - top_two[0])


class ModelScorer:
    """Caches (model id -> QModel + extractor) and (step id, model id -> scores)."""

    def __init__(self, max_cached_steps: int = 256) -> None:
        self._models: dict[int, tuple[QModel, FeatureExtractor]] = {}
        self._scores: OrderedDict[tuple[int, int], StepScores] = OrderedDict()
        self._max = max_cached_steps
        self._lock = threading.Lock()

    def scores(self, session: Session, *, task: str, library: LoadedLibrary, step_id: int,
               cloud_n3: np.ndarray) -> StepScores | None:
        """Scores of the newest model of ``task`` on ``library``; None if there is none."""
        row = session.scalar(select(TrainedModel).where(TrainedModel.task == task,
                                                        TrainedModel.library_id == library.row_id)
                             .order_by(TrainedModel.id.desc()).limit(1))
        if row is None or not isinstance(row.parameters, dict) or "qmodel" not in row.parameters:
            return None
        key = (step_id, row.id)
        with self._lock:
            if key in self._scores:
                self._scores.move_to_end(key)
                return self._scores[key]
            model, extractor = self._model_locked(row, library)
            q_a = model.q_values(extractor.state_features(np.asarray(cloud_n3, np.float64)))
            names = library.library.names
            result = StepScores(row.id, {name: float(q) for name, q in zip(names, q_a, strict=True)},
                                names[int(np.argmax(q_a))])
            self._scores[key] = result
            if len(self._scores) > self._max:
                self._scores.popitem(last=False)
            return result

    def q_values(self, row: TrainedModel, library: LoadedLibrary, cloud_n3: np.ndarray) -> np.ndarray:
        """``row``'s Q-values (library order) at a state observed as ``cloud_n3``; ValueError or
        KeyError if this library cannot rebuild the model's features."""
        with self._lock:  # an extractor caches registrations: one state at a time
            model, extractor = self._model_locked(row, library)
            return model.q_values(extractor.state_features(np.asarray(cloud_n3, np.float64)))

    def _model_locked(self, row: TrainedModel, library: LoadedLibrary) -> tuple[QModel, FeatureExtractor]:
        if row.id not in self._models:
            model = QModel.from_dict(row.parameters["qmodel"])
            self._models[row.id] = (model, extractor_for_model(model, library.library))
        return self._models[row.id]
