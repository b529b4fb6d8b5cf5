"""Benchmark runner: episodes of a policy from initial states, success rates, executors.

Index letters: e = episode.

An episode starts at a benchmark state; at each step the policy chooses a segment from the state's
noise-free cloud, the transition executes it (or the policy's own simulation of it is reused), and
the episode ends with success when the goal knot is tied (``Outcome.reached``: the knot survives
the pull test, ``core.sim.pull``), with the outcome's failure cause when an action fails (failures
are terminal, as in the lookahead's search: -inf), or with ``"step_limit"`` after ``max_actions``
actions without the knot. A loose knot the pull rejects does not end the episode: the policy acts
on from the (unpulled) settled rope, as lookahead and the oracle do in their searches.

Records keep both verdicts: ``StepRecord.knot`` (loose) and ``StepRecord.pulled``;
``EpisodeResult.success`` is the pulled one and ``loose_success`` the paper's criterion (the loose
goal knot at some step without failure: the episodes agree with the old protocol up to that step,
so it is the count the old protocol gives). Episode files written before the pull test have
neither: they read as ``judged_by="loose"`` (``success`` is the loose verdict, ``pulled`` None).

Policies are described by a picklable ``PolicySpec`` so that each worker builds one once
(``EpisodeRunner``, the per-worker setup of ``run_episodes``). Episodes run on any
``core.parallel.executor.Executor``: serial, a local pool of spawned processes (the default) or Ray.
Results do not depend on the executor: every outcome is a function of (state, action) only.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from core.benchmark.mdp import MDPParams, Transition, observe
from core.benchmark.policies import Decision, DecisionContext, Lookahead, NearestNeighbour, Policy, Reactive
from core.benchmark.stats import SuccessSummary
from core.demos.library import DemoLibrary, read_library
from core.knots import KnotType
from core.learning.features import FeatureExtractor
from core.learning.qmodel import QModel
from core.parallel.executor import Check, Executor, WorkerSetup, make_executor
from core.sim.pull import PullVerdict
from core.sim.state import RopeState

PolicyKind = Literal["nn", "reactive", "lookahead"]
EpisodeFailure = Literal["cloud_too_small", "infeasible", "misgrasp", "off_table", "exploded", "step_limit"]
JudgedBy = Literal["pull", "loose"]  # "loose": a record from before the pull test (no pulled verdicts)


@dataclass(frozen=True)
class EpisodeConfig:
    """What an episode needs to know about its task."""

    task: str
    goal: KnotType
    max_actions: int
    mdp: MDPParams = field(default_factory=MDPParams)

    @classmethod
    def for_task(cls, task: str) -> EpisodeConfig:
        from core.benchmark.tasks import get_task

        spec = get_task(task)
        return cls(task=task, goal=spec.goal, max_actions=spec.max_actions,
                   mdp=MDPParams(rope=spec.rope, gripper=spec.gripper, goal=spec.goal, pull=spec.pull))


@dataclass(frozen=True)
class PolicySpec:
    """A picklable description of a policy. ``model_json``: ``QModel.to_json()`` (reactive and
    lookahead; the feature extractor is rebuilt from its provenance ``"features"`` entry)."""

    kind: PolicyKind
    library_path: str
    model_json: str | None = None
    width: int = 3
    depth: int = 3
    parallel_registration: bool = True

    def __post_init__(self) -> None:
        if self.kind not in ("nn", "reactive", "lookahead"):
            raise ValueError(f"unknown policy kind {self.kind!r}")
        if self.kind != "nn" and self.model_json is None:
            raise ValueError(f"policy {self.kind!r} needs a model")

    @property
    def label(self) -> str:
        return f"lookahead(w{self.width},d{self.depth})" if self.kind == "lookahead" else self.kind

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind, "library_path": self.library_path, "label": self.label}
        if self.kind == "lookahead":
            d.update(width=self.width, depth=self.depth)
        return d


def extractor_for_model(model: QModel, library: DemoLibrary, *, parallel: bool = True) -> FeatureExtractor:
    spec = model.provenance.get("features")
    if not isinstance(spec, dict):
        raise ValueError("the model's provenance has no 'features' entry (train it with core.learning.training)")
    return FeatureExtractor.from_spec(library, spec, parallel=parallel)


def build_policy(spec: PolicySpec, transition: Transition, *, library: DemoLibrary | None = None) -> Policy:
    """The policy ``spec`` describes; lookahead simulates with ``transition``."""
    library = library if library is not None else read_library(spec.library_path)
    if spec.kind == "nn":
        return NearestNeighbour(FeatureExtractor(library, "bias_cost", parallel=spec.parallel_registration))
    assert spec.model_json is not None
    model = QModel.from_json(spec.model_json)
    extractor = extractor_for_model(model, library, parallel=spec.parallel_registration)
    if spec.kind == "reactive":
        return Reactive(model, extractor)
    return Lookahead(model, extractor, transition, width=spec.width, depth=spec.depth)


# ----------------------------------------------------------------------------------------------
# Episodes


@dataclass(frozen=True)
class StepRecord:
    """One action of an episode: ``knot`` the loose verdict, ``pulled`` the pull test's (None when
    not pulled: the loose knot was not the goal, the action failed, or an old record)."""

    action: str
    knot: str
    n_crossings: int
    failure: str | None
    registration_cost: float
    decision_seconds: float
    simulated_by_policy: bool
    pulled: PullVerdict | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k != "pulled"}
        # NaN (nothing registered: cloud too small) is not JSON: stored as null
        d = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}
        d["pulled"] = None if self.pulled is None else self.pulled.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StepRecord:
        pulled = d.get("pulled")
        return cls(action=d["action"], knot=d["knot"], n_crossings=int(d["n_crossings"]), failure=d["failure"],
                   registration_cost=float("nan") if d["registration_cost"] is None else float(d["registration_cost"]),
                   decision_seconds=float(d["decision_seconds"]), simulated_by_policy=bool(d["simulated_by_policy"]),
                   pulled=None if pulled is None else PullVerdict.from_dict(pulled))


@dataclass(frozen=True)
class EpisodeResult:
    """One episode: ``index`` into the state set, actions taken, success (the knot survived the
    pull test), failure cause (None on success), wall time (decisions + executions).
    ``loose_success``: the loose goal knot was tied at some step (the paper's criterion);
    ``judged_by``: "loose" for records from before the pull test (``success`` is then the loose
    verdict and no step has a pulled verdict)."""

    index: int
    actions: tuple[str, ...]
    success: bool
    failure: EpisodeFailure | None
    final_knot: str
    wall_seconds: float
    steps: tuple[StepRecord, ...] = ()
    loose_success: bool = False
    judged_by: JudgedBy = "pull"

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["actions"] = list(self.actions)
        d["steps"] = [s.to_dict() for s in self.steps]
        d["n_actions"] = self.n_actions
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EpisodeResult:
        old = "judged_by" not in d  # written before the pull test: loose verdicts only
        success = bool(d["success"])
        return cls(index=int(d["index"]), actions=tuple(d["actions"]), success=success,
                   failure=d["failure"], final_knot=str(d["final_knot"]), wall_seconds=float(d["wall_seconds"]),
                   steps=tuple(StepRecord.from_dict(s) for s in d.get("steps", [])),
                   loose_success=success if old else bool(d["loose_success"]),
                   judged_by="loose" if old else d["judged_by"])


def run_episode(policy: Policy, start_state: RopeState, *, config: EpisodeConfig, transition: Transition,
                index: int = 0) -> EpisodeResult:
    """Run ``policy`` from ``start_state`` until the knot, a failure or ``config.max_actions``."""
    t0 = time.perf_counter()
    state = start_state
    actions: list[str] = []
    steps: list[StepRecord] = []
    knot = "unknot"
    loose = False
    library_segments = {s.name: s for s in _policy_library(policy).segments}
    for t in range(config.max_actions):
        cloud = observe(state, config.mdp)
        t_dec = time.perf_counter()
        decision: Decision = policy.choose(state, cloud, context=DecisionContext(
            goal=config.goal, step=t, remaining=config.max_actions - t))
        dec_s = time.perf_counter() - t_dec
        outcome = decision.outcome
        by_policy = outcome is not None
        if outcome is None:
            outcome = transition(state, library_segments[decision.name], scene_cloud_n3=cloud)
        actions.append(decision.name)
        knot = outcome.knot
        loose = loose or outcome.loosely_reached(config.goal)
        steps.append(StepRecord(decision.name, outcome.knot, outcome.n_crossings, outcome.failure,
                                float(outcome.registration_cost), dec_s, by_policy, outcome.pulled))
        if outcome.failure is not None:
            return EpisodeResult(index, tuple(actions), False, outcome.failure, knot, time.perf_counter() - t0,
                                 tuple(steps), loose)
        if outcome.reached(config.goal):
            return EpisodeResult(index, tuple(actions), True, None, knot, time.perf_counter() - t0, tuple(steps),
                                 loose)
        state = outcome.next_state
    return EpisodeResult(index, tuple(actions), False, "step_limit", knot, time.perf_counter() - t0, tuple(steps),
                         loose)


def _policy_library(policy: Policy) -> DemoLibrary:
    extractor = getattr(policy, "extractor", None)
    if extractor is None:
        raise TypeError(f"policy {policy!r} has no extractor (its library)")
    library: DemoLibrary = extractor.library
    return library


# ----------------------------------------------------------------------------------------------
# Episodes on an executor


@dataclass(frozen=True)
class EpisodeJob:
    index: int
    state_l13: np.ndarray


ResultCallback = Callable[[EpisodeResult], None]


class EpisodeRunner:
    """A policy built once per worker (``core.parallel.executor.WorkerSetup`` of ``run_episode_job``)."""

    def __init__(self, spec: PolicySpec, config: EpisodeConfig) -> None:
        self.config = config
        self.transition = Transition(config.mdp)
        self.policy = build_policy(spec, self.transition)

    def run(self, job: EpisodeJob) -> EpisodeResult:
        state = RopeState.from_array(job.state_l13, link_length=self.config.mdp.rope.link_length)
        return run_episode(self.policy, state, config=self.config, transition=self.transition, index=job.index)

    def close(self) -> None:
        self.transition.close()


def run_episode_job(runner: EpisodeRunner, job: EpisodeJob) -> EpisodeResult:
    return runner.run(job)


def run_episodes(spec: PolicySpec, config: EpisodeConfig, jobs: Sequence[EpisodeJob], *, executor: Executor,
                 on_result: ResultCallback | None = None, check: Check | None = None) -> list[EpisodeResult]:
    """The episodes of ``jobs`` on ``executor`` (each worker builds the policy once); ``on_result`` as
    each finishes (any order); results in job order. With more than one worker, registration inside
    workers runs single-threaded (the cores are busy with episodes; the results are the same)."""
    if executor.workers > 1:
        spec = dataclasses.replace(spec, parallel_registration=False)
    results: dict[int, EpisodeResult] = {}
    for k, result in executor.map(run_episode_job, jobs, setup=WorkerSetup(EpisodeRunner, (spec, config)),
                                  check=check):
        results[k] = result
        if on_result is not None:
            on_result(result)
    return [results[k] for k in range(len(jobs))]


# ----------------------------------------------------------------------------------------------
# Evaluation


@dataclass(frozen=True)
class EvaluationResult:
    policy: dict[str, Any]
    task: str
    states: str
    episodes: tuple[EpisodeResult, ...]
    wall_seconds: float
    model_path: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def summary(self) -> SuccessSummary:
        """Successes: knots that survive the pull test (loose ones for ``judged_by == "loose"``)."""
        return SuccessSummary.from_outcomes(e.success for e in self.episodes)

    @property
    def loose_summary(self) -> SuccessSummary:
        """Successes by the paper's criterion: the loose goal knot at some step."""
        return SuccessSummary.from_outcomes(e.loose_success for e in self.episodes)

    @property
    def judged_by(self) -> JudgedBy:
        """"loose" if any episode was recorded before the pull test."""
        return "loose" if any(e.judged_by == "loose" for e in self.episodes) else "pull"

    def failure_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for e in self.episodes:
            key = "success" if e.failure is None else e.failure
            counts[key] = counts.get(key, 0) + 1
        return dict(sorted(counts.items()))

    def to_dict(self) -> dict[str, Any]:
        succ = [e for e in self.episodes if e.success]
        return {
            "policy": self.policy, "task": self.task, "states": self.states, "model_path": self.model_path,
            "summary": self.summary.to_dict(), "loose_summary": self.loose_summary.to_dict(),
            "judged_by": self.judged_by, "failure_counts": self.failure_counts(),
            "mean_actions_success": float(np.mean([e.n_actions for e in succ])) if succ else None,
            "mean_episode_seconds": float(np.mean([e.wall_seconds for e in self.episodes])),
            "wall_seconds": self.wall_seconds, "extra": self.extra,
            "episodes": [e.to_dict() for e in self.episodes],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvaluationResult:
        return cls(policy=d["policy"], task=d["task"], states=d["states"],
                   episodes=tuple(EpisodeResult.from_dict(e) for e in d["episodes"]),
                   wall_seconds=float(d["wall_seconds"]), model_path=d.get("model_path"), extra=d.get("extra", {}))


def evaluate(spec: PolicySpec, states: Sequence[RopeState], *, config: EpisodeConfig,
             executor: Executor | None = None, progress: ResultCallback | None = None,
             indices: Iterable[int] | None = None, states_name: str = "", model_path: str | None = None,
             check: Check | None = None) -> EvaluationResult:
    """Run ``spec`` from each of ``states`` (episode e gets ``indices[e]``, default e) on ``executor``
    (default: a local pool of all cores, closed afterwards); ``check``: see ``core.parallel.executor``."""
    idx = list(indices) if indices is not None else list(range(len(states)))
    if len(idx) != len(states):
        raise ValueError(f"{len(idx)} indices for {len(states)} states")
    jobs = [EpisodeJob(i, s.to_array()) for i, s in zip(idx, states, strict=True)]
    t0 = time.perf_counter()
    if executor is None:
        with make_executor(kind="local") as own:
            episodes = run_episodes(spec, config, jobs, executor=own, on_result=progress, check=check)
    else:
        episodes = run_episodes(spec, config, jobs, executor=executor, on_result=progress, check=check)
    return EvaluationResult(spec.describe(), config.task, states_name, tuple(episodes), time.perf_counter() - t0,
                            model_path)


def write_result(result: EvaluationResult, path: str | Path) -> None:
    import json

    Path(path).write_text(json.dumps(result.to_dict(), indent=1, allow_nan=False) + "\n", encoding="utf-8")


def read_result(path: str | Path) -> EvaluationResult:
    import json

    return EvaluationResult.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))


__all__ = ["EpisodeConfig", "EpisodeJob", "EpisodeResult", "EpisodeRunner", "EvaluationResult", "PolicySpec",
           "build_policy", "evaluate", "extractor_for_model", "read_result", "run_episode", "run_episode_job",
           "run_episodes", "write_result"]
