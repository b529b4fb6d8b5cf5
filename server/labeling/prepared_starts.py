"""The next execution's start, prepared while the labeler works on the current one.

When an execution starts with a random seed, the server draws the seed of the next start of the
same task and kind at once and, in worker time that candidate simulations leave idle
(``SimulationService.run_in_background``), makes its initial state and simulates its top candidates.
The next random start takes that seed: its candidates are there already, or as many as finished,
and the rest are queued as usual.

A prepared start is a cache of what that start would compute anyway. It runs the same worker
functions on the same inputs, so the same seed gives the same state and outcomes whether prepared
or not. It lives in memory only, and nothing reaches the database until a start takes it.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import secrets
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
from server.labeling.tasks import TaskInfo

log = logging.getLogger(__name__)

StartKey = tuple[str, str, int]  # (task, initial_state_from, library row id)
# seed -> the start's state, cloud and candidates in rank order (runs in the preparing thread)
MakeStart = Callable[[int], tuple[np.ndarray, np.ndarray, list[Candidate]]]


@dataclass
class PreparedStart:
    key: StartKey
    seed: int
    count: int  # candidates to simulate
    state: np.ndarray | None = None
    cloud: np.ndarray | None = None
    candidates: list[Candidate] = field(default_factory=list)  # not in a session yet
    simulations: dict[str, cf.Future[SimOutput]] = field(default_factory=dict)  # segment -> its simulation
    taken: bool = False

    def finished(self) -> dict[str, SimOutput]:
        return {name: f.result() for name, f in self.simulations.items() if f.done() and not f.cancelled()
                and f.exception() is None}

    def summary(self) -> dict[str, Any]:
        task, initial_state_from, _ = self.key
        return {"task": task, "initial_state_from": initial_state_from, "seed": self.seed,
                "state_ready": self.state is not None, "candidates_ready": len(self.finished()),
                "candidates_total": self.count}


class StartPreparer:
    """At most one prepared start per (task, initial_state_from, library)."""

    def __init__(self, simulator: SimulationService, *, count: int, max_frames: int) -> None:
        self.simulator = simulator
        self.count = count
        self.max_frames = max_frames
        self._lock = threading.Lock()
        self._prepared: dict[StartKey, PreparedStart] = {}

    def prepare(self, key: StartKey, lib: LoadedLibrary, info: TaskInfo, make_start: MakeStart) -> None:
        """Start preparing the next start for ``key`` unless one is prepared already."""
        if self.count == 0:
            return
        with self._lock:
            if key in self._prepared:
                return
            prepared = self._prepared[key] = PreparedStart(key, secrets.randbelow(2**31), self.count)
        threading.Thread(target=self._run, args=(prepared, lib, info, make_start),
                         name=f"prepare-start-{key[0]}", daemon=True).start()

    def take(self, key: StartKey) -> PreparedStart | None:
        """The prepared start for ``key`` if its state is ready (it is then no longer prepared);
        simulations that have not started are cancelled, running ones go on."""
        with self._lock:
            prepared = self._prepared.get(key)
            if prepared is None or prepared.state is None:
                return None
            del self._prepared[key]
            prepared.taken = True
            for future in prepared.simulations.values():
                future.cancel()  # only those not started yet
        return prepared

    def summaries(self) -> list[dict[str, Any]]:
        with self._lock:
            return [p.summary() for p in self._prepared.values()]

    def _run(self, prepared: PreparedStart, lib: LoadedLibrary, info: TaskInfo, make_start: MakeStart) -> None:
        try:
            state, cloud, candidates = make_start(prepared.seed)
        except Exception as error:  # noqa: BLE001 - a start is then made the usual way
            log.info("could not prepare a start of %s: %s", prepared.key[0], error)
            with self._lock:
                if self._prepared.get(prepared.key) is prepared:
                    del self._prepared[prepared.key]
            return
        with self._lock:
            if prepared.taken:
                return
            prepared.state, prepared.cloud, prepared.candidates = state, cloud, candidates
            for candidate in candidates[:prepared.count]:
                job = SimJob(mdp=info.mdp, state_l13=state, segment=lib.library[candidate.segment_name],
                             max_frames=self.max_frames)
                prepared.simulations[candidate.segment_name] = self.simulator.run_in_background(
                    sim_worker.simulate, job)
