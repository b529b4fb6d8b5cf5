"""Steps prepared before a labeler asks for them, in worker time that candidate simulations leave idle.

Two kinds, each a cache of work that the labeler's next action would otherwise start:

* the next random start of a task: after an execution starts with a random seed, the server draws
  the seed of the next start of the same task and kind, makes its initial state, ranks the library
  against it and simulates its top candidates;
* the next step of an execution: once the requested candidates of the current step are simulated,
  the outcome the expert most likely commits (see ``new_steps.prepare_likely_next_step``) is ranked
  and its top candidates simulated.

A start or commit that finds its step prepared takes it. The candidates are there, or as many as
finished: those still running finish into it, and the rest are queued as usual. Prepared work runs
the same worker functions on the same inputs (``SimulationService.run_in_background``), so the
outcomes are the same whether prepared or not. It lives in memory only: nothing reaches the database
until it is taken.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from db.models import Candidate
from server.labeling import sim_worker
from server.labeling.libraries import LoadedLibrary
from server.labeling.sim_worker import SimJob, SimOutput
from server.labeling.simulator import SimulationService
from server.labeling.task_info import TaskInfo

log = logging.getLogger(__name__)

# ("start", task, initial_state_from, library row id) or ("step", execution id)
Key = tuple[Any, ...]
# -> the step's state, cloud and candidates in rank order (runs in the preparing thread)
MakeStep = Callable[[], tuple[np.ndarray, np.ndarray, list[Candidate]]]


def start_key(task: str, initial_state_from: str, library_id: int) -> Key:
    return ("start", task, initial_state_from, library_id)


def step_key(execution_id: int) -> Key:
    return ("step", execution_id)


@dataclass
class PreparedStep:
    key: Key
    count: int  # candidates to simulate
    seed: int | None = None  # of a prepared start
    source: str | None = None  # of a prepared next step: digest of the outcome state it starts from
    state: np.ndarray | None = None
    cloud: np.ndarray | None = None
    candidates: list[Candidate] = field(default_factory=list)  # not in a session yet
    simulations: dict[str, cf.Future[SimOutput]] = field(default_factory=dict)  # segment -> its simulation
    dropped: bool = False

    def finished(self) -> dict[str, SimOutput]:
        return {name: f.result() for name, f in self.simulations.items() if f.done() and not f.cancelled()
                and f.exception() is None}

    def summary(self) -> dict[str, Any]:
        kind, *rest = self.key
        where = ({"task": rest[0], "initial_state_from": rest[1]} if kind == "start" else {"execution_id": rest[0]})
        # a step with fewer candidates than ``count`` (a small library) prepares all it has
        total = len(self.simulations) if self.state is not None else self.count
        return {"kind": kind, **where, "seed": self.seed, "state_ready": self.state is not None,
                "candidates_ready": len(self.finished()), "candidates_total": total}


class Preparer:
    """At most one prepared step per key, and next steps for at most ``max_executions`` executions
    (the most recently prepared: an execution left open in another tab should not keep workers
    busy); ``count`` candidates each (0: prepares nothing)."""

    def __init__(self, simulator: SimulationService, *, count: int, max_frames: int, max_executions: int = 2) -> None:
        self.simulator = simulator
        self.count = count
        self.max_frames = max_frames
        self.max_executions = max_executions
        self._lock = threading.Lock()
        self._prepared: dict[Key, PreparedStep] = {}

    def prepare(self, key: Key, lib: LoadedLibrary, info: TaskInfo, make: MakeStep, *, seed: int | None = None,
                source: str | None = None) -> None:
        """Prepare ``make()``'s step under ``key``, unless ``key`` is prepared from the same ``source``
        already; a step prepared from another source is dropped."""
        if self.count == 0:
            return
        with self._lock:
            old = self._prepared.get(key)
            if old is not None and old.source == source:
                return
            if old is not None:
                self._drop(old)
            steps = [p for p in self._prepared.values() if p.key[0] == "step"]
            if key[0] == "step" and len(steps) >= self.max_executions:
                self._drop(steps[0])  # the least recently prepared
            prepared = self._prepared[key] = PreparedStep(key, self.count, seed=seed, source=source)
        threading.Thread(target=self._run, args=(prepared, lib, info, make), name=f"prepare-{key[0]}",
                         daemon=True).start()

    def take(self, key: Key, *, source: str | None = None) -> PreparedStep | None:
        """The step prepared under ``key`` from ``source`` if its state is ready (it is then no longer
        prepared; simulations that have not started are cancelled, running ones go on)."""
        with self._lock:
            prepared = self._prepared.get(key)
            if prepared is None or prepared.state is None or prepared.source != source:
                return None
            self._drop(prepared)
        return prepared

    def discard(self, key: Key) -> None:
        with self._lock:
            prepared = self._prepared.get(key)
            if prepared is not None:
                self._drop(prepared)

    def summaries(self) -> list[dict[str, Any]]:
        with self._lock:
            return [p.summary() for p in self._prepared.values()]

    def _drop(self, prepared: PreparedStep) -> None:  # under self._lock
        del self._prepared[prepared.key]
        prepared.dropped = True
        for future in prepared.simulations.values():
            future.cancel()  # only those not started yet

    def _run(self, prepared: PreparedStep, lib: LoadedLibrary, info: TaskInfo, make: MakeStep) -> None:
        try:
            state, cloud, candidates = make()
        except Exception as error:  # noqa: BLE001 - the step is then made the usual way
            log.info("could not prepare %s: %s", prepared.key, error)
            with self._lock:
                if self._prepared.get(prepared.key) is prepared:
                    self._drop(prepared)
            return
        with self._lock:
            if prepared.dropped:
                return
            prepared.state, prepared.cloud, prepared.candidates = state, cloud, candidates
            for candidate in candidates[:prepared.count]:
                job = SimJob(mdp=info.mdp, state_l13=state, segment=lib.library[candidate.segment_name],
                             max_frames=self.max_frames)
                prepared.simulations[candidate.segment_name] = self.simulator.run_in_background(
                    sim_worker.simulate, job)
