"""``LabelingContext``: everything the labeling views and actions use, built once by the app
(``app.state.labeling``), and what follows a change of an execution (its pages and viewers told,
its likely next step prepared)."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, defer, sessionmaker

from db.models import Candidate
from server.labeling.events import EventBroker
from server.labeling.libraries import LibraryRegistry
from server.labeling.model_scores import ModelScorer
from server.labeling.new_steps import prepare_likely_next_step
from server.labeling.prepared import Preparer, step_key
from server.labeling.simulator import SimulationService
from server.labeling.views import UNSIMULATED_ARRAYS, candidate_public, goal_of
from server.settings import Settings


@dataclass
class LabelingContext:
    """Everything the labeling actions use; lives on ``app.state.labeling``."""

    settings: Settings
    session_factory: sessionmaker[Session]
    libraries: LibraryRegistry
    simulator: SimulationService
    broker: EventBroker
    viewer: Any = None  # server.viewer.bridge.ViewerBridge, if running
    preparer: Preparer | None = None  # next starts and next steps, prepared in idle worker time
    scorer: ModelScorer = field(default_factory=ModelScorer)
    # Serializes read-then-publish of candidate events: without it, a thread that read "running"
    # could publish after another thread published "done", and the page would show a stale status.
    _candidate_events: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def changed(self, execution_id: int) -> None:
        """After a committed change of an execution: tell its pages and viewers; what was prepared
        for its old current step goes, and its new one may be prepared at once."""
        if self.preparer is not None:
            self.preparer.discard(step_key(execution_id))
        self.broker.publish(execution_id, "execution", {"execution_id": execution_id})
        if self.viewer is not None:
            self.viewer.execution_changed(execution_id)
        prepare_likely_next_step(self, execution_id)

    def candidate_changed(self, execution_id: int, candidate_id: int) -> None:
        """Tell the execution's pages a candidate's stored state (read now, so events arrive in the
        order of the database's changes)."""
        with self._candidate_events, self.session_factory() as session:
            candidate = session.get(Candidate, candidate_id, options=[defer(c) for c in UNSIMULATED_ARRAYS])
            if candidate is None:
                return
            goal = goal_of(session, candidate)
            has_replay = session.scalar(select(Candidate.replay_rope.is_not(None)).where(Candidate.id == candidate_id))
            payload = candidate_public(candidate, goal, has_replay=bool(has_replay))
            self.broker.publish(execution_id, "candidate", payload)
        if payload["status"] in ("done", "error"):
            prepare_likely_next_step(self, execution_id)
