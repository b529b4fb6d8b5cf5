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
            if row.id not in self._models:
                model = QModel.from_dict(row.parameters["qmodel"])
                self._models[row.id] = (model, extractor_for_model(model, library.library))
            model, extractor = self._models[row.id]
            q_a = model.q_values(extractor.state_features(np.asarray(cloud_n3, np.float64)))
            names = library.library.names
            result = StepScores(row.id, {name: float(q) for name, q in zip(names, q_a, strict=True)},
                                names[int(np.argmax(q_a))])
            self._scores[key] = result
            if len(self._scores) > self._max:
                self._scores.popitem(last=False)
            return result
