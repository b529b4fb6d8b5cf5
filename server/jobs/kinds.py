"""The learning job kinds: ``train`` (MMQE on the labels in the database), ``evaluate`` (a policy on
a benchmark state set) and ``auto_label`` (oracle executions written as labels).

Each runs in its own spawned job process (``server.jobs.runner``), which knows only the database:

- The demonstration library of a task is, in this order: ``KNOTLAB_LIBRARY_PATHS`` if that names the
  task, the newest ``libraries`` row of the task whose file exists (the app registers the libraries
  of its settings at start), the shipped ``core/data/{task}_library.h5``. ``train`` uses the library
  most of its labels were made against, ``evaluate`` the library of its model.
- Work is committed in the job's own transactions: one per auto-labelled execution (a cancelled or
  interrupted job keeps what it labelled), one for a trained model, one for an evaluation run.
- Cancellation: simulations in this process check it before every simulated action (a subclass of
  ``core.benchmark.mdp.Transition``); with a process pool (``workers`` > 1) it is checked every second and the
  pool's processes are terminated.

Heavy modules (cvxpy, numba, pybullet) are imported inside the job functions, so the app imports
this module cheaply at start.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import logging
import multiprocessing as mp
import os
import platform
import secrets
import socket
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from db.base import utcnow
from db.models import (
    Candidate,
    CandidateStatus,
    EvaluationEpisode,
    EvaluationRun,
    Execution,
    ExecutionSource,
    ExecutionStatus,
    FailureState,
    Job,
    JobStatus,
    Labeler,
    Library,
    Step,
    TrainedModel,
)
from server.jobs.progress import ProgressReporter
from server.jobs.registry import register_job_kind

if TYPE_CHECKING:
    from core.benchmark.evaluate import EpisodeConfig, EpisodeJob, EpisodeResult, PolicySpec
    from core.benchmark.mdp import Transition
    from core.demos.library import DemoLibrary
    from core.learning.labels import LabelSet
    from core.learning.oracle import OracleResult

log = logging.getLogger(__name__)

ORACLE_LABELER = "oracle"
FeatureSetName = Literal["bias_cost", "bias_cost_ee", "bias_cost_landmarks", "all"]
_SPAWN = mp.get_context("spawn")


class JobError(Exception):
    """A job cannot run with these parameters on this data (the job fails with this message)."""


def _check_task(task: str) -> str:
    from core.benchmark.tasks import TASKS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    return task


def _cpu_count() -> int:
    return os.cpu_count() or 1


# ----------------------------------------------------------------------------------------------
# Parameters


class TrainParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: str = Field(description="Train on the complete executions of this task.")
    features: FeatureSetName = "bias_cost"
    C: float = Field(100.0, gt=0, description="Weight of the margin slacks.")
    D: float = Field(1.0, ge=0, description="Weight of the Bellman residuals.")
    source: Literal["all", "human", "oracle"] = Field("all", description="Whose labels to train on.")
    subset_size: int | None = Field(None, ge=1, description="Train on a random subset of this many executions.")
    subset_seed: int = Field(0, ge=0)
    n_landmarks: int = Field(70, ge=1, le=1000, description="Landmark states (landmark feature sets only).")
    landmark_seed: int = Field(0, ge=0)

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str) -> str:
        return _check_task(task)


class EvaluateParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: str
    policy: Literal["nn", "reactive", "lookahead"] = "reactive"
    model_id: int | None = Field(None, ge=1, description="The trained model (reactive, lookahead).")
    model_from_job_id: int | None = Field(
        None, ge=1, description="Evaluate the model this train job produced (instead of model_id)."
    )
    states: str = Field(
        "holdout",
        pattern=r"^(eval|holdout|seed:[0-9]{1,10})$",
        description="The shipped eval or holdout split (first n states), or n states drawn with seed S (seed:S).",
    )
    n: int = Field(20, ge=1, le=100)
    width: int = Field(3, ge=1, le=10, description="Lookahead beam width.")
    depth: int = Field(3, ge=1, le=10, description="Lookahead depth.")
    workers: int | None = Field(None, ge=1, le=64, description="Episode processes (default: all cores).")

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str) -> str:
        return _check_task(task)

    @model_validator(mode="after")
    def _one_model(self) -> EvaluateParams:
        if self.model_id is not None and self.model_from_job_id is not None:
            raise ValueError("give model_id or model_from_job_id, not both")
        return self


def _fresh_seed() -> int:
    from core.benchmark.tasks import EVAL_SEED, HOLDOUT_SEED

    while True:
        seed = secrets.randbelow(2**31)
        if seed not in (EVAL_SEED, HOLDOUT_SEED):
            return seed


class AutoLabelParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: str
    n: int = Field(ge=1, le=200, description="Executions to label.")
    # Filled in when the job is enqueued, so that a rerun labels the same starts.
    seed: int = Field(
        default_factory=_fresh_seed,
        ge=0,
        lt=2**31,
        description="Seed of the perturbed starts (default: a fresh one); never the eval/holdout seeds.",
    )
    start: Literal["perturbed", "library"] = Field(
        "perturbed",
        description="perturbed: benchmark-style perturbations of library starts; library: the library's "
        "step-0 start states themselves, in turn.",
    )
    start_segment: str | None = Field(
        None,
        max_length=128,
        description="Start from this library segment's start state (perturbed or as is) rather than the "
        "step-0 demonstrations' ones.",
    )
    n_candidates: int = Field(8, ge=1, le=100)
    max_simulations: int = Field(30, ge=1, le=1000)
    broaden: str = Field("", pattern=r"^(\d{1,3}(,\d{1,3}){0,3})?$",
                         description="Narrower search passes first, e.g. 2,4 candidates per state (iterative "
                         "broadening; helps the figure-eight); empty: one pass.")
    guide_model_id: int | None = Field(
        None, ge=1, description="Order each state's candidates by the Q-values of this trained model (of the "
        "task and library being labelled, e.g. trained on earlier labels); default: registration cost.")
    workers: int | None = Field(None, ge=1, le=64, description="Labelling processes (default: all cores).")

    def oracle_params(self, guide: str = "") -> Any:
        from core.learning.oracle import OracleParams

        return OracleParams(n_candidates=self.n_candidates, max_simulations=self.max_simulations,
                            broaden=OracleParams.parse_broaden(self.broaden), guide=guide)

    @model_validator(mode="after")
    def _valid_search(self) -> AutoLabelParams:
        self.oracle_params()  # ValueError (-> 422) on a broadening that does not grow to n_candidates
        return self

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str) -> str:
        return _check_task(task)

    @field_validator("seed")
    @classmethod
    def _not_a_benchmark_seed(cls, seed: int) -> int:
        from core.benchmark.tasks import EVAL_SEED, HOLDOUT_SEED

        if seed in (EVAL_SEED, HOLDOUT_SEED):
            raise ValueError(f"seeds {EVAL_SEED} and {HOLDOUT_SEED} draw the evaluation and holdout states")
        return seed


# ----------------------------------------------------------------------------------------------
# Libraries


@dataclass(frozen=True)
class _ResolvedLibrary:
    path: Path
    row_id: int
    name: str
    library: DemoLibrary


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _configured_path(task: str) -> Path | None:
    from server.settings import settings_from_env

    try:
        paths = settings_from_env().library_paths
    except ValueError as error:
        log.warning("ignoring the KNOTLAB_* settings of this process: %s", error)
        return None
    return next((Path(p).expanduser() for t, p in paths or () if t == task), None)


def _library_row(session: Session, path: Path, task: str, library: DemoLibrary) -> Library:
    """The ``libraries`` row of ``path`` (named as the app names it, ``{stem}@{sha256[:12]}``)."""
    digest = _sha256(path)
    name = f"{path.stem}@{digest[:12]}"
    row = session.scalar(select(Library).where(Library.name == name))
    if row is None:
        row = Library(name=name, task=task, path=str(path), sha256=digest, n_segments=len(library),
                      segment_names=list(library.names))
        session.add(row)
        try:
            session.commit()
        except IntegrityError:  # another process registered it at the same time
            session.rollback()
            row = session.scalars(select(Library).where(Library.name == name)).one()
    return row


def _open_library(session: Session, task: str, path: Path) -> _ResolvedLibrary:
    from core.demos.library import read_library

    path = path.expanduser().resolve()
    if not path.is_file():
        raise JobError(f"the {task} demonstration library {path} does not exist")
    library = read_library(path)
    if library.task != task:
        raise JobError(f"{path} is a library for task {library.task!r}, not {task!r}")
    row = _library_row(session, path, task, library)
    return _ResolvedLibrary(path, row.id, row.name, library)


def resolve_library(session: Session, task: str) -> _ResolvedLibrary:
    """The task's library (see the module docstring for the order)."""
    configured = _configured_path(task)
    if configured is not None:
        return _open_library(session, task, configured)
    for row in session.scalars(select(Library).where(Library.task == task).order_by(Library.id.desc())):
        if Path(row.path).is_file():
            return _open_library(session, task, Path(row.path))
    from core.benchmark.tasks import get_task
    from core.datasets import data_path

    try:
        shipped = data_path(get_task(task).library_file)
    except FileNotFoundError as error:
        raise JobError(f"no demonstration library for task {task!r}: {error}") from None
    return _open_library(session, task, shipped)


def _library_by_id(session: Session, task: str, row_id: int | None) -> _ResolvedLibrary:
    row = session.get(Library, row_id) if row_id is not None else None
    if row is not None and Path(row.path).is_file():
        return _open_library(session, task, Path(row.path))
    return resolve_library(session, task)


# ----------------------------------------------------------------------------------------------
# Cancellation-aware execution


def _make_checked_transition(params: Any, check: Callable[[], None]) -> Transition:
    """A ``core.benchmark.mdp.Transition`` that calls ``check`` (which raises ``JobCancelled``) before each action."""
    from core.benchmark.mdp import Transition

    class CheckedTransition(Transition):
        def __call__(self, *args: Any, **kwargs: Any) -> Any:
            check()
            return super().__call__(*args, **kwargs)

    return CheckedTransition(params)


def _kill_pool(pool: cf.ProcessPoolExecutor) -> None:
    # concurrent.futures has no public way to stop running calls: terminate its processes.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(5.0)
        if process.is_alive():
            process.kill()
            process.join(5.0)


def _guarded_init(initializer: Callable[..., None], *args: Any) -> None:
    from core.parallel.worker_guard import exit_with_parent  # a killed job worker leaves no orphans computing

    exit_with_parent()
    initializer(*args)


def _pool_map(
    *,
    n_workers: int,
    initializer: Callable[..., None],
    initargs: tuple[Any, ...],
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    on_result: Callable[[int, Any], None],
    progress: ProgressReporter,
) -> None:
    """``fn`` over ``items`` in ``n_workers`` spawned processes; ``on_result(k, result)`` as each
    finishes. Cancellation is checked every second; on any error the pool is terminated at once."""
    pool = cf.ProcessPoolExecutor(max_workers=n_workers, mp_context=_SPAWN, initializer=_guarded_init,
                                  initargs=(initializer, *initargs))
    try:
        pending = {pool.submit(fn, item): k for k, item in enumerate(items)}
        while pending:
            done, _ = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
            for future in done:
                on_result(pending.pop(future), future.result())
            progress.check_cancelled()
    except BaseException:
        _kill_pool(pool)
        raise
    pool.shutdown(wait=True)


class _JobExecutor:
    """A ``core.benchmark.evaluate.Executor`` for job processes: episodes in this process (cancellation checked
    before every simulated action) when ``n_workers`` is 1, else in a pool of spawned processes."""

    def __init__(self, progress: ProgressReporter, n_workers: int) -> None:
        self.progress = progress
        self.n_workers = n_workers

    def map(self, spec: PolicySpec, config: EpisodeConfig, jobs: Sequence[EpisodeJob], *,
            on_result: Callable[[EpisodeResult], None] | None = None) -> list[EpisodeResult]:
        from core.benchmark.evaluate import build_policy, run_episode
        from core.sim.state import RopeState

        results: dict[int, EpisodeResult] = {}
        if self.n_workers <= 1 or len(jobs) <= 1:
            transition = _make_checked_transition(config.mdp, self.progress.check_cancelled)
            try:
                policy = build_policy(spec, transition)
                for k, job in enumerate(jobs):
                    state = RopeState.from_array(job.state_l13, link_length=config.mdp.rope.link_length)
                    results[k] = run_episode(policy, state, config=config, transition=transition, index=job.index)
                    if on_result is not None:
                        on_result(results[k])
            finally:
                transition.close()
        else:
            from core.benchmark.evaluate import PolicySpec, _init_worker, _run_job

            # As LocalProcessExecutor: the cores are busy with episodes, registration single-threaded.
            single = PolicySpec(spec.kind, spec.library_path, spec.model_json, spec.width, spec.depth,
                                parallel_registration=False)

            def done(k: int, result: EpisodeResult) -> None:
                results[k] = result
                if on_result is not None:
                    on_result(result)

            _pool_map(n_workers=min(self.n_workers, len(jobs)), initializer=_init_worker, initargs=(single, config),
                      fn=_run_job, items=list(jobs), on_result=done, progress=self.progress)
        return [results[k] for k in range(len(jobs))]


# ----------------------------------------------------------------------------------------------
# train


def _provenance() -> dict[str, Any]:
    from core.benchmark.tasks import git_revision

    return {"git_revision": git_revision(), "host": socket.gethostname(), "python": platform.python_version(),
            "numpy": np.__version__}


def _source_of_failures(session: Session, labels: LabelSet) -> dict[int, str]:
    """failure_id -> "human" / "oracle" (the source of its execution, else its labeler)."""
    execution_ids = {f.execution_id for f in labels.failures if f.execution_id is not None}
    sources = dict(session.execute(select(Execution.id, Execution.source).where(Execution.id.in_(execution_ids))).all())
    out = {}
    for f in labels.failures:
        source = sources.get(f.execution_id) if f.execution_id is not None else None
        if source is not None:
            out[f.failure_id] = str(source.value)
        else:
            out[f.failure_id] = "oracle" if f.labeler == ORACLE_LABELER else "human"
    return out


def train(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Fits MMQE on the labelled (complete) executions of a task and stores the model."""
    from core.learning.labels import LabelSet
    from core.learning.training import TrainConfig, subsets, train_model
    from db.export import label_set_from_db

    p = TrainParams.model_validate(params)
    progress(0.0, "reading the labels")
    with progress.session_factory() as session:
        labels = label_set_from_db(session, task=p.task, include_incomplete=False)
        failure_source = _source_of_failures(session, labels)
        runs = [r for r in labels.runs if r.steps and (p.source == "all" or r.source == p.source)]
        failures = tuple(f for f in labels.failures if p.source == "all" or failure_source[f.failure_id] == p.source)
        if not runs:
            which = "" if p.source == "all" else f"{p.source}-labelled "
            raise JobError(f"no complete {which}{p.task} executions to train on: label some first")
        # The library most of these labels were made against (features are per library segment).
        library_ids = dict(session.execute(
            select(Execution.id, Execution.library_id).where(Execution.id.in_([r.execution_id for r in runs]))).all())
        counts: dict[int, int] = {}
        for r in runs:
            if library_ids.get(r.execution_id) is not None:
                counts[library_ids[r.execution_id]] = counts.get(library_ids[r.execution_id], 0) + 1
        best = max(counts, key=lambda i: (counts[i], i)) if counts else None
        lib = _library_by_id(session, p.task, best)
    names = set(lib.library.names)
    usable = [r for r in runs if all(s.action in names for s in r.steps)]
    skipped = [r.execution_id for r in runs if r not in usable]
    if not usable:
        raise JobError(f"none of the {len(runs)} labelled executions uses only segments of the library {lib.name}")
    if skipped:
        log.warning("train: %d executions use segments not in %s and are left out: %s", len(skipped), lib.name, skipped)
    subset = None
    if p.subset_size is not None:
        subset = subsets(len(usable), p.subset_size, n_subsets=1, seed=p.subset_seed)[0]
        usable = [usable[i] for i in subset]
    label_set = LabelSet(tuple(usable), failures, p.task)
    config = TrainConfig(feature_set=p.features, C=p.C, D=p.D, n_landmarks=p.n_landmarks,
                         landmark_seed=p.landmark_seed)
    n_states = label_set.n_steps + len(label_set.all_failures)

    def featurised(done: int, total: int) -> None:
        message = f"features of {done}/{total} states" if done < total else "solving the MMQE quadratic program"
        progress(0.9 * done / max(total, 1), message)

    progress(0.0, f"features of 0/{n_states} states")
    model = train_model(lib.library, label_set, config, task=p.task, progress=featurised,
                        provenance={"library": lib.name, "job_id": progress.job_id})
    progress(0.95, "storing the model")
    fit = model.provenance["fit"]
    execution_ids = [r.execution_id for r in usable]
    failure_ids = [f.failure_id for f in failures]
    suffix = f"_n{p.subset_size}_s{p.subset_seed}" if p.subset_size is not None else ""
    name = f"{p.task} {p.features} C={p.C:g} D={p.D:g}{suffix} ({p.source})"
    with progress.session_factory() as session:
        row = TrainedModel(
            name=name[:128], task=p.task, feature_set=p.features, C=p.C, D=p.D,
            weights=np.asarray(model.weights_m, np.float64),
            parameters={"train_params": p.model_dump(mode="json"), "qmodel": model.to_dict()},
            label_snapshot={"execution_ids": execution_ids, "failure_state_ids": failure_ids, "source": p.source,
                            "subset": subset, "skipped_execution_ids": skipped},
            n_labelled_steps=label_set.n_steps, library_id=lib.row_id, job_id=progress.job_id,
            provenance=_provenance(),
        )
        session.add(row)
        session.commit()
        model_id = row.id
    progress(1.0, f"model {model_id}: {len(usable)} executions, {label_set.n_steps} states, {fit['status']}")
    return {
        "model_id": model_id,
        "n_executions": len(usable),
        "n_states": label_set.n_steps,
        "n_failure_states": len(label_set.all_failures),
        "skipped_execution_ids": skipped,
        "library": lib.name,
        "fit": {k: fit[k] for k in ("status", "objective", "norm_w_sq", "sum_xi", "n_states_with_slack", "sum_abs_nu",
                                    "sum_zeta", "solve_time_s", "wall_time_s") if k in fit},
    }


# ----------------------------------------------------------------------------------------------
# evaluate


def _qmodel_json(row: TrainedModel) -> str:
    from core.learning.qmodel import QModel

    qmodel = row.parameters.get("qmodel") if isinstance(row.parameters, dict) else None
    if qmodel is None:
        raise JobError(f"model {row.id} stores no QModel (parameters['qmodel']); retrain it")
    return QModel.from_dict(qmodel).to_json()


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
    row = session.get(TrainedModel, model_id)
    if row is None:
        raise JobError(f"model {model_id} not found")
    if row.task != p.task:
        raise JobError(f"model {model_id} was trained for {row.task}, not {p.task}")
    return row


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
        model_json = _qmodel_json(model) if model is not None else None
        lib = _library_by_id(session, p.task, model.library_id if model is not None else None)
    states, states_name = _states(p, lib.library, progress)
    if not states:
        raise JobError(f"the {states_name} state set of {p.task} is empty")
    spec = PolicySpec(p.policy, str(lib.path), model_json if p.policy != "nn" else None, width=p.width,
                      depth=p.depth)
    workers = min(p.workers or _cpu_count(), len(states))
    wins = [0, 0]

    def episode_done(result: EpisodeResult) -> None:
        wins[0] += int(result.success)
        wins[1] += 1
        progress(wins[1] / len(states), f"{wins[1]}/{len(states)} episodes, {wins[0]} succeeded")

    progress(0.0, f"{spec.label} on {len(states)} {states_name} states ({workers} processes)")
    result = run_evaluation(spec, states, config=EpisodeConfig.for_task(p.task),
                            executor=_JobExecutor(progress, workers), progress=episode_done,
                            states_name=states_name)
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


# ----------------------------------------------------------------------------------------------
# auto_label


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


_ORACLE: Any = None  # (Oracle, start states) of this process


def _init_oracle(library_path: str, config: EpisodeConfig, oracle_params: Any, start_segment: str | None,
                 check: Callable[[], None] | None = None) -> None:
    global _ORACLE
    from core.demos.library import read_library
    from core.learning.oracle import Oracle
    from core.sim.state import RopeState

    library = read_library(library_path)
    transition = _make_checked_transition(config.mdp, check) if check is not None else None
    oracle = Oracle(library, config=config, params=oracle_params, transition=transition,
                    parallel_registration=check is not None)
    link = config.mdp.rope.link_length
    starts = [RopeState.from_array(s.rope_state_l13, link_length=link) for s in library
              if (s.name == start_segment if start_segment is not None else s.kind == "demo" and s.step == 0)]
    if not starts and start_segment is not None:
        raise JobError(f"the library {library_path} has no segment {start_segment!r}")
    if not starts:
        raise JobError(f"the library {library_path} has no step-0 demonstrations to start from")
    _ORACLE = (oracle, starts)


def _label_one(item: tuple[int, int | None]) -> _Labelled:
    """Label execution ``k`` from the start drawn with ``seed`` (None: library start k, in turn; a
    ``start_segment`` is the only library start)."""
    from core.benchmark.mdp import observe
    from core.learning.oracle import start_state

    k, seed = item
    oracle, starts = _ORACLE
    start = starts[k % len(starts)] if seed is None else start_state(oracle, starts, seed)
    result = oracle.label(start, execution_id=k, seed=seed)
    final_l13 = final_cloud = None
    if result.found:
        last = result.run.steps[-1]
        from core.sim.state import RopeState

        state = RopeState.from_array(last.state_l13, link_length=oracle.config.mdp.rope.link_length)
        # A cache hit: the oracle just simulated it.
        outcome = oracle.cache.get(state, last.cloud_n3, oracle.library.index(last.action))
        final_l13, final_cloud = outcome.next_state.to_array(), outcome.next_cloud_n3
    return _Labelled(k, seed, start.to_array(), observe(start, oracle.config.mdp), result, final_l13, final_cloud)


def _close_oracle() -> None:
    global _ORACLE
    if _ORACLE is not None:
        _ORACLE[0].close()
        _ORACLE = None


def start_seeds(seed: int, n: int) -> list[int]:
    """Per-execution start seeds of an auto_label job: 31-bit (they are stored in ``executions.seed``),
    a function of (seed, index) like the benchmark sets' draw seeds, and never one of those."""
    from core.benchmark.tasks import EVAL_SEED, HOLDOUT_SEED, SET_SIZE, draw_seeds

    reserved = set(draw_seeds(EVAL_SEED, SET_SIZE)) | set(draw_seeds(HOLDOUT_SEED, SET_SIZE))
    out: list[int] = []
    extra = 0
    while len(out) < n:
        candidates = [s >> 1 for s in draw_seeds(seed, n + extra)]
        out = [s for s in dict.fromkeys(candidates) if s not in reserved][:n]
        extra += 8
    return out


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
        for c in labelled.candidates:
            if c.segment in seen:
                continue
            seen.add(c.segment)
            step.candidates.append(Candidate(
                rank=c.rank, segment_name=c.segment, registration_cost=c.registration_cost,
                sim_status=CandidateStatus(c.sim_status), knot_type=c.knot_type or None,
                n_crossings=None if c.n_crossings < 0 else c.n_crossings, failure_cause=c.failure_cause or None))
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
        step = by_state.get(np.asarray(f.state_l13, np.float64).tobytes())
        session.add(FailureState(task=task, execution_id=execution.id, step_id=step.id if step is not None else None,
                                 state=f.state_l13, cloud_xyz=f.cloud_n3, labeler_id=labeler_id))
    return execution


def _retrain_every_n() -> int:
    from server.settings import settings_from_env

    try:
        return settings_from_env().retrain_every_n_executions
    except ValueError:
        return 0


def _guide_json(session: Session, model_id: int | None, *, task: str, library: _ResolvedLibrary) -> str:
    """The QModel JSON of trained model ``model_id`` ("" for None), checked against the labelling's task
    and library (its features are per library segment)."""
    if model_id is None:
        return ""
    row = session.get(TrainedModel, model_id)
    if row is None:
        raise JobError(f"guide model {model_id} not found")
    if row.task != task:
        raise JobError(f"guide model {model_id} was trained for {row.task}, not {task}")
    if row.library_id != library.row_id:
        raise JobError(f"guide model {model_id} was trained on another library, not {library.name} "
                       "(the one this job labels with)")
    return _qmodel_json(row)


def auto_label(params: dict[str, Any], progress: ProgressReporter) -> dict[str, Any]:
    """Labels executions with the simulator-search oracle and stores them as oracle labels."""
    from core.benchmark.evaluate import EpisodeConfig
    from server.jobs.retrain import on_execution_completed

    p = AutoLabelParams.model_validate(params)
    config = EpisodeConfig.for_task(p.task)
    with progress.session_factory() as session:
        lib = resolve_library(session, p.task)
        labeler_id = _oracle_labeler(session).id
        oracle_params = p.oracle_params(_guide_json(session, p.guide_model_id, task=p.task, library=lib))
    if p.start_segment is not None and p.start_segment not in lib.library.names:
        raise JobError(f"the library {lib.name} has no segment {p.start_segment!r}")
    seeds: Iterable[int | None] = start_seeds(p.seed, p.n) if p.start == "perturbed" else [None] * p.n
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

    workers = min(p.workers or _cpu_count(), p.n)
    progress(0.0, f"labelling {p.n} {p.task} executions ({workers} processes)")
    if workers <= 1:
        _init_oracle(str(lib.path), config, oracle_params, p.start_segment, progress.check_cancelled)
        try:
            for item in items:
                store(item[0], _label_one(item))
        finally:
            _close_oracle()
    else:
        _pool_map(n_workers=workers, initializer=_init_oracle,
                  initargs=(str(lib.path), config, oracle_params, p.start_segment), fn=_label_one,
                  items=items, on_result=store, progress=progress)
    with progress.session_factory() as session:
        n_oracle = session.scalar(select(func.count()).select_from(Execution).where(
            Execution.task == p.task, Execution.source == ExecutionSource.ORACLE,
            Execution.status == ExecutionStatus.COMPLETE)) or 0
    return {"n": p.n, "seed": p.seed, "library": lib.name, "guide_model_id": p.guide_model_id,
            "execution_ids": sorted(execution_ids), **counts, "oracle_complete_total": int(n_oracle)}


register_job_kind("train", train, TrainParams, description="Fit MMQE on the labelled executions of a task.")
register_job_kind("evaluate", evaluate, EvaluateParams,
                  description="Run a policy from benchmark initial states; store success rate and episodes.")
register_job_kind("auto_label", auto_label, AutoLabelParams,
                  description="Label executions with the simulator-search oracle (stored as oracle labels).")

__all__ = ["AutoLabelParams", "EvaluateParams", "JobError", "TrainParams", "auto_label", "evaluate",
           "resolve_library", "start_seeds", "train"]
