"""How a new execution's start state is chosen besides at random (``order`` of ``POST /executions``).

* ``agreement``: a start state that another labeller labelled (step 0 committed) and this labeller has
  not started from, the oldest first, so that two labellers' choices at the same state can be compared
  (``server.labeling.agreement``). A start state is identified by ``Execution.start_digest``.
* ``active``: of a pool of random starts, drawn as the random order draws them, the one where a trained
  model is least sure: the smallest Q-margin between its two best actions, so that the label teaches
  it most. Cost per pool start: a perturbation (settling the rope, in a simulation worker; the pool is
  spread over the workers), observing its cloud and one cheap registration of the whole library for the
  model's features. No candidate is simulated. The chosen start is then ranked like any other start.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from core.benchmark.mdp import observe
from core.sim.state import RopeState
from db.models import Execution, Labeler, Step, TrainedModel
from server.labeling import sim_worker
from server.labeling.errors import Conflict, InvalidInput, NotFound
from server.labeling.libraries import LoadedLibrary
from server.labeling.model_scores import q_margin
from server.labeling.new_steps import library_start, require_perturbation
from server.labeling.task_info import TaskInfo

if TYPE_CHECKING:
    from server.labeling.context import LabelingContext

MIN_CLOUD_POINTS = 4  # fewer: nothing to register against (as prepare_step)


@dataclass(frozen=True)
class ChosenStart:
    seed: int | None
    state: np.ndarray
    offer: dict[str, Any]  # server.schemas.labeling.StartOffer


def agreement_start(session: Session, *, task: str, library_id: int, labeler: Labeler) -> ChosenStart:
    """The oldest start state of ``task`` on this library labelled by someone else, not yet by ``labeler``."""
    started_by_me = (select(Execution.start_digest)
                     .where(Execution.labeler_id == labeler.id, Execution.start_digest.is_not(None)))
    source = session.scalar(
        select(Execution)
        .join(Step, (Step.execution_id == Execution.id) & (Step.index == 0))
        .where(Execution.task == task, Execution.library_id == library_id, Execution.start_digest.is_not(None),
               Step.action.is_not(None), Step.labeler_id != labeler.id,
               Execution.start_digest.not_in(started_by_me))
        .order_by(Execution.id).limit(1))
    if source is None:
        raise Conflict(f"no start state of task {task!r} is waiting for {labeler.name}: none that another labeller "
                       "labelled and you have not (start one with order 'random')")
    labelled_by = sorted(set(session.scalars(
        select(Labeler.name).join(Step, Step.labeler_id == Labeler.id)
        .join(Execution, Step.execution_id == Execution.id)
        .where(Execution.start_digest == source.start_digest, Step.index == 0, Step.action.is_not(None)))))
    offer = {"order": "agreement", "shared_from_execution": source.id, "labelled_by": labelled_by}
    return ChosenStart(source.seed, np.asarray(source.initial_state, np.float64), offer)


def ordering_model(session: Session, *, task: str, lib: LoadedLibrary, model_id: int | None) -> TrainedModel:
    """``model_id``'s row, checked to score states of ``task`` on ``lib``; or the newest such model."""
    if model_id is None:
        row = session.scalar(select(TrainedModel)
                             .where(TrainedModel.task == task, TrainedModel.library_id == lib.row_id)
                             .order_by(TrainedModel.id.desc()).limit(1))
        if row is None:
            raise Conflict(f"no model of task {task!r} was trained on library {lib.name}: train one first, or start "
                           "with order 'random'")
    else:
        row = session.get(TrainedModel, model_id)
        if row is None:
            raise NotFound(f"model {model_id} not found")
        if row.task != task:
            raise InvalidInput(f"model {model_id} was trained for task {row.task!r}, not {task!r}")
        if row.library_id != lib.row_id:
            raise InvalidInput(f"model {model_id} was trained on another library than {lib.name}, which task {task!r} "
                               "labels against")
    if not isinstance(row.parameters, dict) or "qmodel" not in row.parameters:
        raise InvalidInput(f"model {row.id} has no Q-model to score states with")
    return row


def least_sure_start(ctx: LabelingContext, session: Session, lib: LoadedLibrary, info: TaskInfo, *, mode: str,
                     model_id: int | None, seeds: list[int]) -> ChosenStart:
    """Of the starts drawn with ``seeds``, the one with the smallest Q-margin (ties: the first)."""
    began = time.perf_counter()
    row = ordering_model(session, task=info.name, lib=lib, model_id=model_id)
    states = [library_start(lib, seed=seed, start_segment=None) for seed in seeds]
    if mode == "perturbed":
        require_perturbation()
        states = ctx.simulator.call_all(sim_worker.perturbed_start,
                                        [(info.mdp, state, seed) for state, seed in zip(states, seeds, strict=True)])
    pool: list[dict[str, Any]] = []
    for seed, state in zip(seeds, states, strict=True):
        cloud = observe(RopeState.from_array(state, link_length=info.rope.link_length), info.mdp)
        if len(cloud) < MIN_CLOUD_POINTS:
            continue
        try:
            q_a = ctx.scorer.q_values(row, lib, cloud)
        except (ValueError, KeyError) as error:
            raise InvalidInput(f"model {row.id} cannot score states of library {lib.name}: {error}") from None
        pool.append({"seed": seed, "q_margin": q_margin(q_a), "state": state})
    if not pool:
        raise Conflict("no start of the pool could be observed (every cloud too small): try again")
    chosen = min(pool, key=lambda start: start["q_margin"])
    offer = {"order": "active", "model_id": row.id, "q_margin": chosen["q_margin"],
             "pool": [{"seed": p["seed"], "q_margin": p["q_margin"]} for p in pool],
             "seconds": time.perf_counter() - began}
    return ChosenStart(chosen["seed"], chosen["state"], offer)
