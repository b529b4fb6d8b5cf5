"""Candidate simulations in a pool of spawned worker processes, results written as each finishes.

Design:
- One ``core.parallel`` executor with ``workers`` workers, created in the app lifespan: a local
  pool of spawned processes (the server process runs numba/OpenMP registrations and must not
  fork) or Ray (``KNOTLAB_EXECUTOR=ray``). A worker that dies is replaced and its simulation run
  once more by the executor; stopping kills the workers at once (a simulation takes seconds).
- The service keeps its own queue and hands the pool at most ``workers`` jobs at a time, so a
  candidate is marked ``running`` exactly when a process takes it (the pool's own queue would hide
  that) and queued work of a step that stopped being current can be dropped (``drop_step``).
- Requests are served first come, first served; within a request, in rank order. A candidate that
  is queued or running is never queued twice.
- Results are written by one writer thread: the candidate row gets status, outcome, the pull
  test's verdict, outcome state and the replay (float32, at most ``max_frames`` frames of the
  action, then those of the pull). A result is written only if its step
  still holds the state it was computed from (undo + recommit, resample), compared by digest.
- On a clean stop, running candidates go back to pending (still requested); after a crash the next
  start does the same (``reset_running``) and re-queues them (``LabelingService.recover``): the
  database never shows a candidate as done without its result.
- ``seconds_per_candidate``: the mean wall time of the last simulations (those of earlier runs, read
  from the database at start, until this one has its own), for the page's estimate of what is left.
- Background work (``run_in_background``, e.g. preparing the next execution's start) uses only
  the time candidates leave idle: it starts when no candidate is queued, one job at a time, so
  with two or more workers a labeler's next request always finds a free one.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import hashlib
import heapq
import itertools
import logging
import queue
import threading
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from core.benchmark.mdp import MDPParams
from core.parallel.executor import Executor, make_executor
from db.base import utcnow
from db.models import Candidate, CandidateStatus, Step
from db.session import execute_update
from server.labeling import sim_worker
from server.labeling.sim_worker import SimJob, SimOutput

log = logging.getLogger(__name__)

SimExecutorKind = Literal["local", "ray"]  # core.parallel.executor kinds that can serve submissions


def state_digest(state: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(state).tobytes()).hexdigest()


@dataclass(order=True)
class SimRequest:
    sort_key: tuple[int, int]
    candidate_id: int = field(compare=False)
    step_id: int = field(compare=False)
    execution_id: int = field(compare=False)
    segment_name: str = field(compare=False)
    state_sha: str = field(compare=False)
    job: SimJob = field(compare=False, repr=False)

    @property
    def key(self) -> tuple[int, str]:
        return (self.candidate_id, self.state_sha)


RECENT_SIMULATIONS = 20  # how many simulation times the estimate of a candidate's time averages
Listener = Callable[[int, int], None]  # (execution_id, candidate_id) after a status change


@dataclass
class _BackgroundJob:
    func: Callable[..., Any]
    args: tuple[Any, ...]
    result: cf.Future[Any] = field(default_factory=cf.Future)


def result_values(out: SimOutput) -> dict[str, Any]:
    """The candidate columns a finished simulation fills in."""
    return {
        "sim_status": CandidateStatus.DONE,
        "error": None,
        "knot_type": out.knot_type,
        "n_crossings": out.n_crossings,
        "failure_cause": out.failure,
        "outcome_state": out.outcome_state_l13,
        "replay_rope": out.replay_rope_tk3,
        "replay_grippers": out.replay_grippers_tg44,
        "replay_opening": out.replay_opening_tg,
        "replay_time": out.replay_time_t,
        "pull_verdict": out.pull_verdict,
        "pull_replay_from": out.replay_pull_from,
        "sim_seconds": out.sim_seconds,
        "updated_at": utcnow(),
    }


def reset_running(session_factory: sessionmaker[Session]) -> int:
    """Running candidates (their process is gone) become pending again; returns how many."""
    with session_factory() as session:
        n = execute_update(
            session,
            update(Candidate).where(Candidate.sim_status == CandidateStatus.RUNNING).values(
                sim_status=CandidateStatus.PENDING
            ),
        )
        session.commit()
    return n


class SimulationService:
    def __init__(
        self, session_factory: sessionmaker[Session], *, workers: int, max_frames: int,
        listener: Listener | None = None, executor: SimExecutorKind = "local", ray_address: str | None = None,
    ) -> None:
        self.session_factory = session_factory
        self.workers = workers
        self.max_frames = max_frames
        self.listener = listener
        self.executor_kind = executor
        self.ray_address = ray_address
        self._pool: Executor | None = None
        self._lock = threading.Lock()
        self._queue: list[SimRequest] = []
        self._known: set[tuple[int, str]] = set()  # (candidate id, state digest) queued or in flight
        self._in_flight: dict[cf.Future[SimOutput], SimRequest] = {}
        self._results: queue.Queue[tuple[SimRequest | _BackgroundJob, cf.Future[Any]] | None] = queue.Queue()
        self._background: list[_BackgroundJob] = []  # first in, first out
        self._background_running: _BackgroundJob | None = None
        self._writer: threading.Thread | None = None
        self._seq = itertools.count()
        self._stopping = False
        self._recent_seconds: deque[float] = deque(maxlen=RECENT_SIMULATIONS)

    # -- lifecycle --------------------------------------------------------------------------------

    def start(self) -> None:
        # never serial: a submission must not run in the thread that queues it
        self._pool = make_executor(kind=self.executor_kind, workers=self.workers, ray_address=self.ray_address,
                                   single_process_serial=False)
        self._writer = threading.Thread(target=self._write_loop, name="candidate-writer", daemon=True)
        self._writer.start()
        try:
            with self.session_factory() as session:
                earlier = session.scalars(select(Candidate.sim_seconds).where(Candidate.sim_seconds.is_not(None))
                                          .order_by(Candidate.updated_at.desc()).limit(RECENT_SIMULATIONS)).all()
        except OperationalError:  # a database without the schema (the service used on its own): no history
            earlier = []
        with self._lock:
            self._recent_seconds.extend(float(x) for x in reversed(earlier) if x is not None)

    def seconds_per_candidate(self) -> float | None:
        """Mean wall time (s) of a candidate's simulation lately, in one worker; None if none is known."""
        with self._lock:
            return float(np.mean(self._recent_seconds)) if self._recent_seconds else None

    def warm_up(self, mdp: MDPParams) -> None:
        """Start every worker process now and let it import the simulator (in the background)."""
        assert self._pool is not None
        for _ in range(self.workers):
            self._pool.submit(sim_worker.warm_up, mdp)

    def call(self, func: Callable[..., Any], *args: Any, timeout: float = 300.0) -> Any:
        """Run ``func(*args)`` in a worker process and wait for it (e.g. a perturbation)."""
        assert self._pool is not None
        return self._pool.submit(func, *args).result(timeout=timeout)

    def call_all(self, func: Callable[..., Any], arg_tuples: Iterable[tuple[Any, ...]], *,
                 timeout: float = 300.0) -> list[Any]:
        """``call`` for several argument tuples at once (each worker takes one), results in order."""
        assert self._pool is not None
        futures = [self._pool.submit(func, *args) for args in arg_tuples]
        return [future.result(timeout=timeout) for future in futures]

    def run_in_background(self, func: Callable[..., Any], *args: Any) -> cf.Future[Any]:
        """Queue ``func(*args)`` for a worker that candidate simulations leave idle (see the module
        docstring); the returned future can be cancelled until the job starts."""
        job = _BackgroundJob(func, args)
        with self._lock:
            if self._stopping:
                job.result.cancel()
                return job.result
            self._background.append(job)
        self._fill()
        return job.result

    def stop(self) -> None:
        with self._lock:
            self._stopping = True
            self._queue.clear()
            for job in self._background:
                job.result.cancel()
            self._background.clear()
            if self._background_running is not None and not self._background_running.result.done():
                self._background_running.result.set_exception(RuntimeError("the simulation service stopped"))
            running = [request.candidate_id for request in self._in_flight.values()]
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.close()  # a simulation takes seconds: its worker is killed, not waited for
        self._results.put(None)
        if self._writer is not None:
            self._writer.join(10)
        if running:
            with self.session_factory() as session:
                execute_update(
                    session,
                    update(Candidate)
                    .where(Candidate.id.in_(running), Candidate.sim_status == CandidateStatus.RUNNING)
                    .values(sim_status=CandidateStatus.PENDING),
                )
                session.commit()

    # -- queue ------------------------------------------------------------------------------------

    def make_request(
        self, *, candidate: Candidate, step: Step, segment: Any, mdp: MDPParams, request_seq: int
    ) -> SimRequest:
        job = SimJob(mdp=mdp, state_l13=np.asarray(step.state), segment=segment, max_frames=self.max_frames)
        return SimRequest(
            sort_key=(request_seq, candidate.rank),
            candidate_id=candidate.id,
            step_id=step.id,
            execution_id=step.execution_id,
            segment_name=candidate.segment_name,
            state_sha=state_digest(step.state),
            job=job,
        )

    def next_request_seq(self) -> int:
        return next(self._seq)

    def submit(self, requests: Iterable[SimRequest]) -> list[int]:
        """Queue the requests whose candidates are not queued or running yet; returns their ids."""
        added = []
        with self._lock:
            if self._stopping:
                return []
            for request in requests:
                if request.key in self._known:
                    continue
                self._known.add(request.key)
                heapq.heappush(self._queue, request)
                added.append(request.candidate_id)
        self._fill()
        return added

    def adopt(self, request: SimRequest, future: cf.Future[SimOutput]) -> bool:
        """Let a simulation already under way (a background job's future) fill in ``request``'s
        candidate when it finishes, as if it had been queued for it; False if it is queued already."""
        with self._lock:
            if self._stopping or request.key in self._known:
                return False
            self._known.add(request.key)
        if not self._mark_running(request):
            with self._lock:
                self._known.discard(request.key)
            return False
        future.add_done_callback(lambda f: self._results.put((request, f)))
        self._notify(request)
        return True

    def drop_step(self, step_id: int) -> None:
        """Forget queued (not running) work of a step; its candidates stay requested and pending."""
        with self._lock:
            kept = [r for r in self._queue if r.step_id != step_id]
            for r in self._queue:
                if r.step_id == step_id:
                    self._known.discard(r.key)
            self._queue = kept
            heapq.heapify(self._queue)

    def is_known(self, candidate_id: int, state_sha: str) -> bool:
        with self._lock:
            return (candidate_id, state_sha) in self._known

    def _fill(self) -> None:
        started: list[SimRequest] = []
        with self._lock:
            busy = len(self._in_flight) + (self._background_running is not None)
            while self._queue and busy < self.workers and self._pool is not None:
                request = heapq.heappop(self._queue)
                if not self._mark_running(request):
                    self._known.discard(request.key)  # deleted or finished meanwhile
                    continue
                try:
                    future = self._pool.submit(sim_worker.simulate, request.job)
                except RuntimeError:  # the executor is closed
                    self._known.discard(request.key)
                    break
                self._in_flight[future] = request
                future.add_done_callback(functools.partial(self._put_result, request))
                started.append(request)
                busy += 1
            self._start_background(busy)
        for request in started:
            self._notify(request)

    def _put_result(self, item: SimRequest | _BackgroundJob, future: cf.Future[Any]) -> None:
        self._results.put((item, future))

    def _start_background(self, busy: int) -> None:
        # under self._lock, after the candidates: only into a worker that no candidate wants
        while (not self._queue and self._background_running is None and self._background and busy < self.workers
               and self._pool is not None):
            job = self._background.pop(0)
            if not job.result.set_running_or_notify_cancel():
                continue  # cancelled while queued
            try:
                future = self._pool.submit(job.func, *job.args)
            except RuntimeError as error:  # the executor is closed
                job.result.set_exception(error)
                return
            self._background_running = job
            future.add_done_callback(functools.partial(self._put_result, job))

    def _finish_background(self, job: _BackgroundJob, future: cf.Future[Any]) -> None:
        error = cf.CancelledError() if future.cancelled() else future.exception()
        with self._lock:
            self._background_running = None
        if job.result.done():  # failed by stop()
            return
        if error is not None:
            job.result.set_exception(error)
        else:
            job.result.set_result(future.result())

    def _mark_running(self, request: SimRequest) -> bool:
        with self.session_factory() as session:
            n = execute_update(
                session,
                update(Candidate)
                .where(Candidate.id == request.candidate_id, Candidate.step_id == request.step_id,
                       Candidate.segment_name == request.segment_name,
                       Candidate.sim_status == CandidateStatus.PENDING)
                .values(sim_status=CandidateStatus.RUNNING),
            )
            session.commit()
        return n == 1

    def _notify(self, request: SimRequest) -> None:
        if self.listener is not None:
            try:
                self.listener(request.execution_id, request.candidate_id)
            except Exception:  # noqa: BLE001 - a listener must not stop the simulations
                log.exception("candidate listener failed")

    # -- results ----------------------------------------------------------------------------------

    def _write_loop(self) -> None:
        while True:
            item = self._results.get()
            if item is None:
                return
            request, future = item
            if isinstance(request, _BackgroundJob):
                self._finish_background(request, future)
                if not self._stopping:
                    self._fill()
                continue
            with self._lock:
                self._in_flight.pop(future, None)
                stopping = self._stopping
                self._known.discard(request.key)
            if not stopping and not future.cancelled():
                try:
                    self._write(request, future)
                except Exception:  # noqa: BLE001
                    log.exception("could not write the result of candidate %s", request.candidate_id)
                self._notify(request)
            if not stopping:
                self._fill()

    def _write(self, request: SimRequest, future: cf.Future[SimOutput]) -> None:
        values: dict[str, Any]
        error = future.exception()
        if error is not None:
            text = "".join(traceback.format_exception_only(type(error), error)).strip()
            log.warning("candidate %s (%s) failed: %s", request.candidate_id, request.segment_name, text)
            values = {"sim_status": CandidateStatus.ERROR, "error": text[:2000]}
        else:
            values = result_values(future.result())
            with self._lock:
                self._recent_seconds.append(float(values["sim_seconds"]))
        with self.session_factory() as session:
            state = session.scalar(select(Step.state).where(Step.id == request.step_id))
            if state is None or state_digest(state) != request.state_sha:
                log.info("dropping the result of candidate %s: its step changed", request.candidate_id)
                return
            execute_update(
                session,
                update(Candidate)
                .where(Candidate.id == request.candidate_id, Candidate.step_id == request.step_id,
                       Candidate.segment_name == request.segment_name)
                .values(**values),
            )
            session.commit()
