"""The ``evaluate`` job: a policy from benchmark initial states, stored as an ``evaluation_runs`` row with
its episodes (in one transaction). It uses the library of its model (the task's without one), and
runs episodes on the executor of ``server.jobs.executor`` (this process, spawned ones or Ray), which its
cancellation stops.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import EvaluationEpisode, EvaluationRun, Job, JobStatus, TrainedModel
from server.jobs.common import JobError, job_library, qmodel_json, trained_model
from server.jobs.executor import job_executor, job_workers
from server.jobs.params import EvaluateParams
from server.jobs.progress import ProgressReporter

if TYPE_CHECKING:
    from core.benchmark.evaluate import EpisodeResult
    from core.demos.library import DemoLibrary


def _model_row(session: Session, p: EvaluateParams) -> TrainedModel | None:
    if p.policy == "nn" and p.model_id is None and p.model_from_job_id is None:
        return None
    model_id = p.model_id
    if p.model_from_job_id is not None:
        job = session.get(Job, p.model_from_job_id)
        if job is None:
            raise JobError(f"job {p.model_from_job_id} not found")
        if job.status != JobStatus.SUCCEEDED or not isinstance(job.result, dict) or "model_id" not in job.result:
            raise JobError(f"job {job.id} ({job.kind}, {job.status.value}) produced no model")
        model_id = int(job.result["model_id"])
    if model_id is None:
        row = session.scalars(select(TrainedModel).where(TrainedModel.task == p.task)
                              .order_by(TrainedModel.id.desc())).first()
        if row is None:
            raise JobError(f"policy {p.policy} needs a model and no {p.task} model has been trained")
        return row
    return trained_model(session, model_id, task=p.task)


def _states(p: EvaluateParams, library: DemoLibrary, progress: ProgressReporter) -> tuple[list[Any], str]:
    from core.benchmark.tasks import build_state_set, load_states

    if p.states.startswith("seed:"):
        progress(0.0, f"drawing {p.n} initial states with seed {p.states[5:]}")
        states = build_state_set(p.task, int(p.states[5:]), p.n, library=library, name=p.states)
        return list(states.states), p.states
    try:
        state_set = load_states(p.task, p.states)
    except (FileNotFoundError, KeyError) as error:
        raise JobError(f"no shipped {p.states} states for {p.task}: {error}") from None
    return list(state_set.states[: p.n]), p.states


def evaluate(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Runs a policy from benchmark initial states and stores the evaluation run."""
    from core.benchmark.evaluate import EpisodeConfig, PolicySpec
    from core.benchmark.evaluate import evaluate as run_evaluation

    p = EvaluateParams.model_validate(params)
    with progress.session_factory() as session:
        model = _model_row(session, p)
        model_id = model.id if model is not None else None
        model_json = qmodel_json(model) if model is not None else None
        lib = job_library(session, p.task, model.library_id if model is not None else None)
    states, states_name = _states(p, lib.library, progress)
    if not states:
        raise JobError(f"the {states_name} state set of {p.task} is empty")
    spec = PolicySpec(p.policy, str(lib.path), model_json if p.policy != "nn" else None, width=p.width,
                      depth=p.depth)
    workers = job_workers(p.workers, len(states))
    wins = [0, 0]

    def episode_done(result: EpisodeResult) -> None:
        wins[0] += int(result.success)
        wins[1] += 1
        progress(wins[1] / len(states), f"{wins[1]}/{len(states)} episodes, {wins[0]} succeeded")

    with job_executor(workers) as executor:
        progress(0.0, f"{spec.label} on {len(states)} {states_name} states ({executor.workers} processes)")
        result = run_evaluation(spec, states, config=EpisodeConfig.for_task(p.task), executor=executor,
                                progress=episode_done, states_name=states_name, check=progress.check_cancelled)
    summary = result.summary
    low, high = summary.interval
    successes = [e.n_actions for e in result.episodes if e.success]
    policy_params: dict[str, Any] = {"label": spec.label, "library": lib.name}
    if p.policy == "lookahead":
        policy_params |= {"width": p.width, "depth": p.depth}
    if model is not None and p.policy != "nn":
        policy_params |= {"feature_set": model.feature_set, "C": model.C, "D": model.D}
    with progress.session_factory() as session:
        run = EvaluationRun(
            policy=p.policy, policy_params=policy_params, task=p.task, state_set=states_name,
            model_id=model_id if p.policy != "nn" else None, n_episodes=len(result.episodes),
            n_success=summary.successes, success_rate=summary.rate, wilson_low=low, wilson_high=high,
            mean_actions=float(np.mean(successes)) if successes else None,
            wall_time_seconds=result.wall_seconds, job_id=progress.job_id,
            episodes=[EvaluationEpisode(index=e.index, success=e.success, n_actions=e.n_actions,
                                        knot_type=e.final_knot, failure_cause=e.failure,
                                        wall_time_seconds=e.wall_seconds) for e in result.episodes],
        )
        session.add(run)
        session.commit()
        evaluation_id = run.id
    progress(1.0, f"{spec.label}: {summary}")
    return {
        "evaluation_id": evaluation_id,
        "success_rate": summary.rate,
        "interval": [low, high],
        "n_episodes": len(result.episodes),
        "n_success": summary.successes,
        "model_id": model_id if p.policy != "nn" else None,
        "failure_counts": result.failure_counts(),
        # Not in evaluation_episodes (no column yet): the actions of each episode.
        "episode_actions": {str(e.index): list(e.actions) for e in result.episodes},
    }


__all__ = ["evaluate"]
