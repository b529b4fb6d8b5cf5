"""Where a labeling step comes from: a start state (``initial_state``), the observed cloud and every
library segment ranked against it (``prepare_step``), and the steps prepared ahead in worker time
the candidate simulations leave idle (``server.labeling.prepared``): the next random start of a
task, and the step after the commit an expert most likely makes (``prepare_likely_next_step``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import defer

from core.benchmark.mdp import observe
from core.sim.state import RopeState
from db.base import utcnow
from db.models import Candidate, CandidateStatus, Execution, ExecutionStatus, Step
from server.labeling import sim_worker
from server.labeling.errors import Conflict, InvalidInput
from server.labeling.libraries import LoadedLibrary, component_dict
from server.labeling.prepared import PreparedStep, step_key
from server.labeling.simulator import result_values, state_digest
from server.labeling.task_info import TaskInfo, known_tasks, perturbation_available, task_info
from server.labeling.views import candidates_of, step_scores, steps_of, ties

if TYPE_CHECKING:
    from server.labeling.context import LabelingContext


def prepare_step(state_l13: np.ndarray, info: TaskInfo, lib: LoadedLibrary | None
                 ) -> tuple[np.ndarray, np.ndarray, list[Candidate]]:
    """A step's state, observed cloud and (if ``lib``) every library segment ranked against it."""
    state = np.asarray(state_l13, np.float64)
    rope = RopeState.from_array(state, link_length=info.rope.link_length)
    cloud = observe(rope, info.mdp)
    candidates: list[Candidate] = []
    if lib is not None and len(cloud) >= 4:  # else nothing to register against: mark it a failure
        ranked = lib.rank(cloud)
        candidates = [
            Candidate(rank=rank, segment_name=name, registration_cost=float(cost),
                      cost_components=component_dict(components), sim_status=CandidateStatus.PENDING)
            for rank, (name, cost, components) in enumerate(zip(ranked.segment_names, ranked.costs,
                                                                 ranked.components, strict=True))
        ]
    return state, cloud, candidates


def initial_state(ctx: LabelingContext, lib: LoadedLibrary, info: TaskInfo, *, seed: int, mode: str,
                  start_segment: str | None, in_background: bool = False) -> np.ndarray:
    """A start state: ``start_segment``'s, or a step-0 segment's chosen by ``seed``; perturbed (with
    ``seed``) in a simulation worker if ``mode`` is "perturbed"."""
    state = library_start(lib, seed=seed, start_segment=start_segment)
    if mode == "perturbed":
        require_perturbation()
        if in_background:  # preparing a start: only in worker time that candidates leave idle
            state = ctx.simulator.run_in_background(sim_worker.perturbed_start, info.mdp, state, seed).result()
        else:
            state = ctx.simulator.call(sim_worker.perturbed_start, info.mdp, state, seed)
    return state


def library_start(lib: LoadedLibrary, *, seed: int, start_segment: str | None) -> np.ndarray:
    """``start_segment``'s recorded start state, or a step-0 segment's chosen by ``seed``."""
    if start_segment is not None:
        try:
            segment = lib.library[start_segment]
        except KeyError:
            raise InvalidInput(f"library {lib.name} has no segment {start_segment!r}") from None
    else:
        starts = [s for s in lib.library if s.step == 0 and s.kind == "demo"] or [s for s in lib.library
                                                                                   if s.step == 0]
        if not starts:
            raise Conflict(f"library {lib.name} has no step-0 segment to start from")
        segment = starts[int(np.random.default_rng(seed).integers(len(starts)))]
    return np.asarray(segment.rope_state_l13, np.float64)


def require_perturbation() -> None:
    if not perturbation_available():
        raise InvalidInput("perturbed initial states need core.benchmark.tasks.perturb, which this installation "
                           "lacks; use initial_state_from='library_start'")


def prepare_likely_next_step(ctx: LabelingContext, execution_id: int) -> None:
    """Once the requested candidates of an execution's current step are simulated, prepare the step
    after the commit the expert most likely makes: the model's pick among the candidates that end
    in neither a failure nor the knot, or without a model the best-ranked of them. Nothing if a
    candidate ties the knot (committing it ends the execution) or the next commit uses up the limit."""
    if ctx.preparer is None:
        return
    with ctx.session_factory() as session:
        execution = session.get(Execution, execution_id, options=[defer(Execution.initial_state)])
        lib = ctx.libraries.by_row_id(execution.library_id) if execution is not None else None
        if (execution is None or lib is None or execution.status != ExecutionStatus.IN_PROGRESS
                or execution.task not in known_tasks()):
            return
        info = task_info(execution.task)
        steps = steps_of(session, execution_id)
        if sum(1 for s in steps if s.action is not None) + 1 >= execution.step_limit:
            return
        requested = [c for c in candidates_of(session, steps[-1].id) if c.requested_at is not None]
        if not requested or any(c.sim_status in (CandidateStatus.PENDING, CandidateStatus.RUNNING) for c in requested):
            return
        done = [c for c in requested if c.sim_status == CandidateStatus.DONE]
        if any(ties(c, info.goal) for c in done):
            return
        progressing = [c for c in done if c.failure_cause is None]
        if not progressing:
            return
        scores = step_scores(session, ctx, execution, steps[-1])
        guess = (max(progressing, key=lambda c: (scores.q_by_segment.get(c.segment_name, -np.inf), -c.rank))
                 if scores is not None else progressing[0])
        outcome = np.asarray(session.scalar(select(Candidate.outcome_state).where(Candidate.id == guess.id)))
    ctx.preparer.prepare(step_key(execution_id), lib, info, lambda: prepare_step(outcome, info, lib),
                         source=state_digest(outcome))


def fill_in_prepared(candidates: list[Candidate], prepared: PreparedStep) -> None:
    """Copy the prepared simulations that finished into the new step's candidates."""
    now = utcnow()
    finished = prepared.finished()
    for candidate in candidates:
        out = finished.get(candidate.segment_name)
        if out is not None:
            for column, value in result_values(out).items():
                setattr(candidate, column, value)
            candidate.requested_at = now


def adopt_running(ctx: LabelingContext, step: Step, lib: LoadedLibrary, info: TaskInfo,
                  prepared: PreparedStep) -> None:
    """Prepared simulations still running finish into the new step's candidates."""
    seq = ctx.simulator.next_request_seq()
    for candidate in step.candidates:
        future = prepared.simulations.get(candidate.segment_name)
        if candidate.sim_status != CandidateStatus.PENDING or future is None or future.cancelled():
            continue
        segment = lib.library[candidate.segment_name]
        request = ctx.simulator.make_request(candidate=candidate, step=step, segment=segment, mdp=info.mdp,
                                             request_seq=seq)
        ctx.simulator.adopt(request, future)  # which tells the pages (its listener)
