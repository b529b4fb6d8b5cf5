"""The ``auto_label`` job: executions labelled automatically, by the judging expert
(``core.learning.expert``, the default, in the rounds of ``knotlab label --auto``), the search teacher
(``core.learning.search_teacher``) or the search oracle (``core.learning.oracle``), stored as oracle
labels, one transaction per execution (a cancelled or interrupted job keeps what it labelled).

Its perturbed starts are those of ``knotlab label --auto`` with the same seed: execution i starts
from the draw ``core.benchmark.tasks.draw_seeds(seed, n)[i]`` through ``core.learning.oracle.start_state``
(as ``core.learning.oracle.label_many``), and that draw seed is the execution's ``seed``. Each
completed execution may trigger automatic retraining (``server.jobs.retrain``).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from core.parallel.executor import WorkerSetup
from db.base import utcnow
from db.models import (
    Candidate,
    CandidateStatus,
    Execution,
    ExecutionSource,
    ExecutionStatus,
    FailureState,
    Labeler,
    Step,
)
from server.jobs.common import ORACLE_LABELER, JobError, job_library, qmodel_json, trained_model
from server.jobs.executor import job_executor, job_workers
from server.jobs.params import AutoLabelParams
from server.jobs.progress import ProgressReporter
from server.labeling.libraries import LoadedLibrary

if TYPE_CHECKING:
    from core.benchmark.evaluate import EpisodeConfig
    from core.learning.expert import Expert, ExpertParams
    from core.learning.oracle import Oracle, OracleParams, OracleResult
    from core.learning.search_teacher import SearchTeacher, SearchTeacherParams

log = logging.getLogger(__name__)


def start_seeds(seed: int, n: int) -> list[int]:
    """The draw seeds of executions 0..n-1 from ``seed``: those of ``knotlab label --auto --seed``
    (``core.learning.oracle.label_many``); execution i depends only on (seed, i)."""
    from core.benchmark.tasks import draw_seeds

    return draw_seeds(seed, n)


@dataclass(frozen=True, eq=False)
class _Labelled:
    """One oracle execution with the states the oracle's result leaves out."""

    k: int
    seed: int | None
    start_l13: np.ndarray
    start_cloud_n3: np.ndarray
    result: OracleResult
    final_l13: np.ndarray | None  # after the last action (None if no path was found)
    final_cloud_n3: np.ndarray | None


class _AutoLabeller:
    """A worker's oracle, expert or search teacher and its start states, built once per worker (the
    ``core.parallel.executor.WorkerSetup`` of ``_label_one``)."""

    def __init__(self, library_path: str, config: EpisodeConfig,
                 oracle_params: OracleParams | ExpertParams | SearchTeacherParams, start_segment: str | None,
                 dagger: bool, parallel_registration: bool) -> None:
        from core.demos.library import read_library
        from core.learning.expert import Expert, ExpertParams
        from core.learning.oracle import Oracle
        from core.learning.search_teacher import SearchTeacher, SearchTeacherParams
        from core.sim.state import RopeState

        library = read_library(library_path)
        self.oracle: Oracle | Expert | SearchTeacher
        if isinstance(oracle_params, ExpertParams):
            self.oracle = Expert(library, config=config, params=oracle_params,
                                 parallel_registration=parallel_registration)
        elif isinstance(oracle_params, SearchTeacherParams):
            self.oracle = SearchTeacher(library, config=config, params=oracle_params,
                                        parallel_registration=parallel_registration)
        else:
            self.oracle = Oracle(library, config=config, params=oracle_params,
                                 parallel_registration=parallel_registration)
        link = config.mdp.rope.link_length
        self.starts = [RopeState.from_array(s.rope_state_l13, link_length=link) for s in library
                       if (s.name == start_segment if start_segment is not None else s.kind == "demo" and s.step == 0)]
        if not self.starts and start_segment is not None:
            raise JobError(f"the library {library_path} has no segment {start_segment!r}")
        if not self.starts:
            raise JobError(f"the library {library_path} has no step-0 demonstrations to start from")
        self.dagger = dagger

    def close(self) -> None:
        self.oracle.close()


def _label_one(worker: _AutoLabeller, item: tuple[int, int | None]) -> _Labelled:
    """Label execution ``k`` from the start drawn with ``seed`` (None: library start k, in turn; a
    ``start_segment`` is the only library start)."""
    from core.benchmark.mdp import observe
    from core.learning.expert import Expert
    from core.learning.oracle import start_state
    from core.sim.state import RopeState

    k, seed = item
    oracle, starts = worker.oracle, worker.starts
    start = starts[k % len(starts)] if seed is None else start_state(oracle, starts, seed)
    if isinstance(oracle, Expert):
        remaining = None
        if worker.dagger:  # as knotlab label --auto: where the rollout model's own run goes wrong
            start, remaining = oracle.policy_start(start, oracle.rollout_policy)
        result = oracle.label(start, execution_id=k, seed=seed, remaining=remaining)
    else:
        result = oracle.label(start, execution_id=k, seed=seed)
    final_l13 = final_cloud = None
    if result.found:
        last = result.run.steps[-1]
        state = RopeState.from_array(last.state_l13, link_length=oracle.config.mdp.rope.link_length)
        # A cache hit: the oracle just simulated it.
        outcome = oracle.cache.get(state, last.cloud_n3, oracle.library.index(last.action))
        final_l13, final_cloud = outcome.next_state.to_array(), outcome.next_cloud_n3
    return _Labelled(k, seed, start.to_array(), observe(start, oracle.config.mdp), result, final_l13, final_cloud)


def _oracle_labeler(session: Session) -> Labeler:
    row = session.scalar(select(Labeler).where(Labeler.name == ORACLE_LABELER))
    if row is None:
        session.add(Labeler(name=ORACLE_LABELER, display_name="automatic labeler (oracle)"))
        try:
            session.commit()
        except IntegrityError:
            session.rollback()
        row = session.scalars(select(Labeler).where(Labeler.name == ORACLE_LABELER)).one()
    return row


def _write_execution(session: Session, item: _Labelled, *, task: str, goal: str, step_limit: int, library_id: int,
                     labeler_id: int, job_id: int) -> Execution:
    run = item.result.run
    now = utcnow()
    execution = Execution(task=task, seed=item.seed, library_id=library_id, initial_state=item.start_l13,
                          source=ExecutionSource.ORACLE, step_limit=step_limit, labeler_id=labeler_id,
                          job_id=job_id, finished_at=now)
    steps: list[Step] = []
    for index, labelled in enumerate(run.steps):
        step = Step(index=index, state=labelled.state_l13, cloud_xyz=labelled.cloud_n3, action=labelled.action,
                    result_is_knot=labelled.knot_after, labeler_id=labeler_id, committed_at=now)
        seen: set[str] = set()
        for record in labelled.candidates:
            if record.segment in seen:
                continue
            seen.add(record.segment)
            step.candidates.append(Candidate(
                rank=record.rank, segment_name=record.segment, registration_cost=record.registration_cost,
                sim_status=CandidateStatus(record.sim_status), knot_type=record.knot_type or None,
                n_crossings=None if record.n_crossings < 0 else record.n_crossings,
                failure_cause=record.failure_cause or None,
                pull_verdict=json.loads(record.pull_verdict) if record.pull_verdict else None))
        steps.append(step)
    for i, step in enumerate(steps):
        outcome = steps[i + 1].state if i + 1 < len(steps) else item.final_l13
        for c in step.candidates:
            if c.segment_name == step.action and outcome is not None:
                c.outcome_state = outcome
    if item.result.found:
        assert item.final_l13 is not None and item.final_cloud_n3 is not None
        # As in the labeling flow, the state the last action reached is an uncommitted last step.
        steps.append(Step(index=len(steps), state=item.final_l13, cloud_xyz=item.final_cloud_n3))
        execution.status = ExecutionStatus.COMPLETE
        execution.knot_type = goal
    else:
        steps.append(Step(index=0, state=item.start_l13, cloud_xyz=item.start_cloud_n3))
        execution.status = ExecutionStatus.FAILED
        execution.failure_cause = (f"the oracle found no way to the {goal} knot within {step_limit} actions "
                                   f"({item.result.n_simulations} simulations)")
    execution.steps = steps
    session.add(execution)
    session.flush()
    by_state = {step.state.tobytes(): step for step in steps}
    for f in run.failure_states:
        at = by_state.get(np.asarray(f.state_l13, np.float64).tobytes())
        session.add(FailureState(task=task, execution_id=execution.id, step_id=at.id if at is not None else None,
                                 state=f.state_l13, cloud_xyz=f.cloud_n3, labeler_id=labeler_id))
    return execution


def _round_model(library_path: str, task: str, labelled: list[_Labelled]) -> str:
    """The expert's next-round model: bias + cost on this job's executions that reached the knot so far."""
    from core.learning.labels import LabelSet
    from core.learning.oracle_bootstrap import train_guide

    runs = tuple(item.result.run for item in sorted(labelled, key=lambda i: i.k) if item.result.found)
    failures = tuple(f for item in labelled if not item.result.found for f in item.result.run.failure_states)
    return train_guide(library_path, LabelSet(runs, failures, task), task=task)


def _retrain_every_n() -> int:
    from server.settings import settings_from_env

    try:
        return settings_from_env().retrain_every_n_executions
    except ValueError:
        return 0


def _guide_qmodel_json(session: Session, model_id: int | None, *, task: str, library: LoadedLibrary) -> str:
    """The QModel JSON of trained model ``model_id`` ("" for None), checked against the labelling's task
    and library (its features are per library segment)."""
    if model_id is None:
        return ""
    row = trained_model(session, model_id, task=task, role="guide model")
    if row.library_id != library.row_id:
        raise JobError(f"guide model {model_id} was trained on another library, not {library.name} "
                       "(the one this job labels with)")
    return qmodel_json(row)


def auto_label(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Labels executions with the simulator-search oracle and stores them as oracle labels."""
    from core.benchmark.evaluate import EpisodeConfig
    from server.jobs.retrain import on_execution_completed

    p = AutoLabelParams.model_validate(params)
    config = EpisodeConfig.for_task(p.task)
    with progress.session_factory() as session:
        lib = job_library(session, p.task)
        labeler_id = _oracle_labeler(session).id
        model = _guide_qmodel_json(session, p.guide_model_id, task=p.task, library=lib)
        if p.labeler == "expert":
            oracle_params = p.expert_params()
        elif p.labeler == "search":
            oracle_params = p.search_params(model)
        else:
            oracle_params = p.oracle_params(model)
    if p.start_segment is not None and p.start_segment not in lib.library.names:
        raise JobError(f"the library {lib.name} has no segment {p.start_segment!r}")
    seeds: list[int | None] = [*start_seeds(p.seed, p.n)] if p.start == "perturbed" else [None] * p.n
    items = list(enumerate(seeds))
    every_n = _retrain_every_n()
    counts = {"complete": 0, "failed": 0, "steps": 0, "failure_states": 0, "simulations": 0}
    execution_ids: list[int] = []

    def store(_: int, item: _Labelled) -> None:
        with progress.session_factory() as session:
            execution = _write_execution(session, item, task=p.task, goal=config.goal, step_limit=config.max_actions,
                                         library_id=lib.row_id, labeler_id=labeler_id, job_id=progress.job_id)
            session.commit()
            execution_ids.append(execution.id)
            complete = execution.status == ExecutionStatus.COMPLETE
        counts["complete" if complete else "failed"] += 1
        counts["steps"] += len(item.result.run.steps)
        counts["failure_states"] += len(item.result.run.failure_states)
        counts["simulations"] += item.result.n_simulations
        done = counts["complete"] + counts["failed"]
        if complete:
            try:
                on_execution_completed(progress.session_factory, task=p.task, every_n=every_n)
            except Exception:  # noqa: BLE001 - the label is saved; retraining is best effort
                log.exception("the retraining hook failed after execution %s completed", execution_ids[-1])
        progress(done / p.n, f"{done}/{p.n} executions labelled, {counts['complete']} reached the knot")

    workers = job_workers(p.workers, p.n)
    labelled: list[_Labelled] = []

    def keep(k: int, item: _Labelled) -> None:
        labelled.append(item)
        store(k, item)

    with job_executor(workers) as executor:
        progress(0.0, f"labelling {p.n} {p.task} executions ({executor.workers} processes, {p.labeler})")
        # the expert's rounds (knotlab label --auto's): each after the first uses a model of the earlier ones
        size = (p.rounds or p.n) if p.labeler == "expert" else p.n
        for start in range(0, p.n, size):
            round_params, dagger = oracle_params, False
            if start and p.labeler == "expert":
                model = _round_model(str(lib.path), p.task, labelled)
                round_params, dagger = replace(oracle_params, rollout_model=model), bool(model)
            chunk = items[start:start + size]
            # in this process registration may use the cores; in workers each runs single-threaded
            setup = WorkerSetup(_AutoLabeller, (str(lib.path), config, round_params, p.start_segment, dagger,
                                                executor.workers == 1))
            for k, item in executor.map(_label_one, chunk, setup=setup, check=progress.check_cancelled):
                keep(chunk[k][0], item)
    with progress.session_factory() as session:
        n_oracle = session.scalar(select(func.count()).select_from(Execution).where(
            Execution.task == p.task, Execution.source == ExecutionSource.ORACLE,
            Execution.status == ExecutionStatus.COMPLETE)) or 0
    return {"n": p.n, "seed": p.seed, "library": lib.name, "guide_model_id": p.guide_model_id,
            "execution_ids": sorted(execution_ids), **counts, "oracle_complete_total": int(n_oracle)}


__all__ = ["auto_label", "start_seeds"]
