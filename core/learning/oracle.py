"""An automatic expert: labels executions by searching with the true simulator (docs/design.md §7).

Index letters: a = action (library segment).

From a start state the oracle looks for a sequence of library segments that ties the goal knot
within the task's action budget, by depth-first search with the true simulator, and commits it as the
labelled execution. What makes it cheap (a simulation costs seconds, registrations milliseconds):

- Candidates at a state: the library in cheap-registration-cost order, with the segments of the
  state's *phase* first, where the phase is the step index of the lowest-cost segment (an expert
  knows which knot-tying step comes next); only the first ``n_candidates`` are ever simulated.
  With a ``guide`` (a trained Q-model, e.g. from earlier labels) the candidates come in the order of
  its Q-values instead: an expert with experience of which demonstrations work from where.
- Simulations are lazy and depth-first: a candidate is simulated only when all earlier ones failed
  to lead to the knot; a child that ties the knot (``Outcome.reached``: it survives the pull test,
  as in lookahead and episodes) ends the search at once; a child that advances the
  phase is searched immediately, one that does not is searched only after all candidates of this
  state were tried (and only if budget remains).
- Outcomes are cached by (state, action); ``max_simulations`` caps one execution's search.
- Optional *iterative broadening* (``broaden``, e.g. (2, 4)): the search first runs with only that
  many candidates per state, then wider, up to ``n_candidates``; each pass reuses the simulations of
  the earlier ones. Without it a first deep path that fails at its last step spends the budget on
  all candidates of that last state; with it, other early choices are tried first (for the
  figure-eight, where the wrap step fails often).

The search prefers, in this order: a knot in the next action, progress through the library's steps,
the lowest registration cost; it is a greedy depth-first search, not a proof that the path is the
shortest. Labels: each state on the found path with the action taken (and the simulated candidates
as ``CandidateRecord`` s). Failure states: the start state when no path was found, and states met
during the search at which every simulated candidate failed (misgrasp, off the table, ...).
Everything is deterministic for a start state (and therefore for a seed).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Union

import numpy as np

from core.benchmark.evaluate import EpisodeConfig, extractor_for_model
from core.benchmark.mdp import Outcome, Transition, observe
from core.benchmark.policies import OutcomeCache
from core.demos.library import DemoLibrary, read_library
from core.learning.features import FeatureExtractor
from core.learning.labels import CandidateRecord, FailureRecord, LabelledRun, LabelledStep, pull_verdict_json
from core.learning.qmodel import QModel
from core.parallel.executor import Executor, WorkerSetup, make_executor
from core.sim.state import RopeState

if TYPE_CHECKING:
    from core.learning.expert import Expert, ExpertParams
    from core.learning.search_teacher import SearchTeacher, SearchTeacherParams

LabelerParams = Union["OracleParams", "ExpertParams", "SearchTeacherParams"]

LABEL_SEED = 3000  # training starts: distinct from the eval (1000) and holdout (2000) seeds


@dataclass(frozen=True)
class OracleDefaults:
    """How ``knotlab label --auto`` searches a task unless told otherwise. ``broaden``: as
    ``--broaden`` ("2,4"); ``bootstrap``: rounds of this many executions, each guided by a model of
    the rounds before (core/learning/oracle_bootstrap.py); 0 = one unguided pass."""

    max_simulations: int = 30
    broaden: str = ""
    bootstrap: int = 0


# The figure-eight's wrap step fails often: its search broadens and, to label 130 executions in about
# an hour on 2 cores, learns from its earlier rounds (docs/results/README.md, "Labelling time").
TASK_ORACLE_DEFAULTS: dict[str, OracleDefaults] = {
    "overhand": OracleDefaults(),
    "figure_eight": OracleDefaults(max_simulations=20, broaden="2,4", bootstrap=30),
}


@dataclass(frozen=True)
class OracleParams:
    n_candidates: int = 8
    max_simulations: int = 30
    step_prior: bool = True
    broaden: tuple[int, ...] = ()  # candidates per state of earlier, narrower passes; () = one pass
    guide: str = ""  # QModel JSON: order each state's candidates by its Q-values; "" = registration cost

    def __post_init__(self) -> None:
        if self.n_candidates < 1 or self.max_simulations < 1:
            raise ValueError("n_candidates and max_simulations must be >= 1")
        widths = (*self.broaden, self.n_candidates)
        if min(widths) < 1 or any(b >= a for a, b in zip(widths[1:], widths, strict=False)):
            raise ValueError(f"broaden must increase from >= 1 to below n_candidates={self.n_candidates}, "
                             f"got {self.broaden}")

    @property
    def widths(self) -> tuple[int, ...]:
        return (*self.broaden, self.n_candidates)

    @staticmethod
    def parse_broaden(text: str) -> tuple[int, ...]:
        """``"2,4"`` -> (2, 4); ``""`` -> ()."""
        return tuple(int(w) for w in text.split(",")) if text else ()


@dataclass(frozen=True, eq=False)
class OracleResult:
    run: LabelledRun
    found: bool
    n_simulations: int
    wall_seconds: float
    seed: int | None = None


@dataclass(eq=False)
class _Search:
    n_sims: int = 0
    budget_hit: bool = False
    dead_ends: list[tuple[RopeState, np.ndarray]] = field(default_factory=list)
    tried: dict[str, list[CandidateRecord]] = field(default_factory=dict)


class Oracle:
    def __init__(self, library: DemoLibrary, *, config: EpisodeConfig, params: OracleParams | None = None,
                 transition: Transition | None = None, parallel_registration: bool = True) -> None:
        self.library = library
        self.config = config
        self.params = params or OracleParams()
        self.transition = transition or Transition(config.mdp)
        self.extractor = FeatureExtractor(library, "bias_cost", parallel=parallel_registration)
        self._guide: tuple[QModel, FeatureExtractor] | None = None
        if self.params.guide:
            model = QModel.from_json(self.params.guide)
            guide_extractor = extractor_for_model(model, library, parallel=parallel_registration)
            if guide_extractor.spec() == self.extractor.spec():  # the same features: register each state once
                guide_extractor = self.extractor
            self._guide = model, guide_extractor
        self.cache = OutcomeCache(self.transition, library.segments, size=512)
        self._steps = np.array([s.step for s in library.segments])

    def close(self) -> None:
        self.transition.close()

    def phase(self, cloud_n3: np.ndarray) -> int:
        return int(self._steps[int(np.argmin(self.extractor.costs(cloud_n3)))])

    def candidates(self, cloud_n3: np.ndarray, width: int | None = None) -> list[int]:
        if self._guide is not None:  # the model's bias weights already say which step comes next
            model, extractor = self._guide
            q_a = model.q_values(extractor.state_features(cloud_n3))
            picked = np.lexsort((np.arange(len(q_a)), -q_a))[: width or self.params.n_candidates]
            return [int(a) for a in picked]
        return [int(a) for a in self._cost_order(cloud_n3)[: width or self.params.n_candidates]]

    def _cost_order(self, cloud_n3: np.ndarray) -> np.ndarray:
        """All actions: the phase's segments first (with ``step_prior``), each group by registration cost."""
        cost_a = self.extractor.costs(cloud_n3)
        phase = int(self._steps[int(np.argmin(cost_a))])
        off = (self._steps != phase) if self.params.step_prior else np.zeros(len(cost_a), bool)
        return np.lexsort((np.arange(len(cost_a)), cost_a, off))

    def _search(self, state: RopeState, cloud: np.ndarray, remaining: int, s: _Search, width: int
                ) -> list[tuple[int, Outcome]] | None:
        from core.benchmark.policies import state_key

        cost_a = self.extractor.costs(cloud)
        phase = self.phase(cloud)
        deferred: list[tuple[int, Outcome]] = []
        outcomes: list[Outcome] = []
        records = s.tried.setdefault(state_key(state), [])
        for a in self.candidates(cloud, width):
            if s.n_sims >= self.params.max_simulations:
                s.budget_hit = True
                return None
            before = self.cache.n_simulated
            out = self.cache.get(state, cloud, a)
            s.n_sims += self.cache.n_simulated - before
            outcomes.append(out)
            name = self.library.names[a]
            if all(r.segment != name for r in records):  # once per state, also over broadening passes
                rank = int(np.sum(cost_a < cost_a[a]))
                records.append(CandidateRecord(name, rank, float(cost_a[a]), "done", out.knot, out.n_crossings,
                                               out.failure or "", pull_verdict_json(out.pulled)))
            if out.reached(self.config.goal):
                return [(a, out)]
            if out.failure is not None or remaining <= 1:
                continue
            if self.phase(out.next_cloud_n3) > phase:
                path = self._search(out.next_state, out.next_cloud_n3, remaining - 1, s, width)
                if path is not None:
                    return [(a, out), *path]
                if s.budget_hit:
                    return None
            else:
                deferred.append((a, out))
        for a, out in deferred:
            path = self._search(out.next_state, out.next_cloud_n3, remaining - 1, s, width)
            if path is not None:
                return [(a, out), *path]
            if s.budget_hit:
                return None
        if outcomes and all(o.failure is not None for o in outcomes) and not any(
                d.equals(state) for d, _ in s.dead_ends):
            s.dead_ends.append((state, cloud))
        return None

    def label(self, start: RopeState, *, execution_id: int = 0, seed: int | None = None) -> OracleResult:
        """Search from ``start`` and return the labelled run (steps along the found path)."""
        from core.benchmark.policies import state_key

        t0 = time.perf_counter()
        s = _Search()
        cloud = observe(start, self.config.mdp)
        path = None
        for width in self.params.widths:
            path = self._search(start, cloud, self.config.max_actions, s, width)
            if path is not None or s.budget_hit:
                break
        steps = []
        state, cl = start, cloud
        for a, out in path or []:
            steps.append(LabelledStep(state.to_array(), cl, self.library.names[a], out.reached(self.config.goal),
                                      candidates=tuple(s.tried.get(state_key(state), ())), labeler="oracle"))
            state, cl = out.next_state, out.next_cloud_n3
        dead = list(s.dead_ends)
        if path is None and not any(d[0].equals(start) for d in dead):
            dead.insert(0, (start, cloud))
        failures = tuple(FailureRecord(d.to_array(), c, self.config.task, execution_id, None, labeler="oracle")
                         for d, c in dead)
        run = LabelledRun(execution_id, self.config.task, seed, tuple(steps), failures, "oracle",
                          "complete" if path is not None else "failed")
        return OracleResult(run, path is not None, s.n_sims, time.perf_counter() - t0, seed)


# ----------------------------------------------------------------------------------------------
# Many executions, on an executor (core.parallel)


def _starts(library: DemoLibrary, config: EpisodeConfig) -> list[RopeState]:
    link = config.mdp.rope.link_length
    return [RopeState.from_array(s.rope_state_l13, link_length=link)
            for s in library if s.kind == "demo" and s.step == 0]


def start_state(oracle: Oracle | Expert | SearchTeacher, starts: list[RopeState], draw_seed: int) -> RopeState:
    """The perturbed start of draw ``draw_seed``: same recipe as ``core.benchmark.tasks.build_state_set``."""
    from core.benchmark.tasks import perturb

    rng = np.random.default_rng(draw_seed)
    src = starts[int(rng.integers(len(starts)))]
    world = oracle.transition.world()
    return perturb(src, rng, world)


class Labeller:
    """A worker's labeler (the oracle, the judging expert or the search teacher) and the library's start
    states, built once (the ``core.parallel.executor.WorkerSetup`` of ``label_job``)."""

    def __init__(self, library_path: str, config: EpisodeConfig, params: LabelerParams, dagger: bool) -> None:
        from core.learning.expert import Expert, ExpertParams
        from core.learning.search_teacher import SearchTeacher, SearchTeacherParams

        library = read_library(library_path)
        self.labeler: Oracle | Expert | SearchTeacher
        if isinstance(params, ExpertParams):
            self.labeler = Expert(library, config=config, params=params, parallel_registration=False)
        elif isinstance(params, SearchTeacherParams):
            self.labeler = SearchTeacher(library, config=config, params=params, parallel_registration=False)
        else:
            self.labeler = Oracle(library, config=config, params=params, parallel_registration=False)
        self.starts = _starts(library, config)
        self.dagger = dagger

    def label(self, execution_id: int, draw_seed: int) -> OracleResult:
        from core.learning.expert import Expert
        from core.learning.search_teacher import SearchTeacher

        labeler = self.labeler
        start = start_state(labeler, self.starts, draw_seed)
        if isinstance(labeler, Expert):
            remaining = None
            if self.dagger:  # start where the rollout policy (the current model) goes wrong
                start, remaining = labeler.policy_start(start, labeler.rollout_policy)
            return labeler.label(start, execution_id=execution_id, seed=draw_seed, remaining=remaining)
        if isinstance(labeler, SearchTeacher) and labeler.rollout_policy is not None:
            start, remaining = labeler.policy_start(start, labeler.policy_steps(draw_seed))
            return labeler.label(start, execution_id=execution_id, seed=draw_seed, remaining=remaining)
        return labeler.label(start, execution_id=execution_id, seed=draw_seed)

    def close(self) -> None:
        self.labeler.close()


def label_job(labeller: Labeller, job: tuple[int, int]) -> OracleResult:
    """Execution ``job[0]`` from the start drawn with seed ``job[1]``."""
    return labeller.label(*job)


def label_many(library_path: str, config: EpisodeConfig, *, n: int, seed: int = LABEL_SEED,
               params: LabelerParams | None = None, n_workers: int = 1, skip: Collection[int] = (),
               on_result: Callable[[OracleResult], None] | None = None, dagger: bool = False,
               executor: Executor | None = None) -> list[OracleResult]:
    """Label executions 0..n-1 except ``skip`` from perturbed starts drawn with ``seed`` (execution i
    starts from ``core.benchmark.tasks.draw_seeds(seed, n)[i]``, so a longer run extends a shorter one),
    on ``executor`` (default: a local pool of ``n_workers`` spawned processes, this process if 1);
    results in execution order. ``params``: the oracle's, or the judging expert's
    (``core.learning.expert.ExpertParams``; with ``dagger`` each execution starts where the expert's
    rollout model goes wrong, see ``Expert.policy_start``), or the search teacher's
    (``core.learning.search_teacher.SearchTeacherParams``; with a ``rollout_model`` each execution starts
    a few of that model's actions in, see ``SearchTeacher.policy_start``)."""
    from core.benchmark.tasks import draw_seeds

    params = params or OracleParams()
    jobs = [job for job in enumerate(draw_seeds(seed, n)) if job[0] not in skip]
    if executor is None:
        with make_executor(kind="local", workers=n_workers) as own:
            return label_many(library_path, config, n=n, seed=seed, params=params, skip=skip, on_result=on_result,
                              dagger=dagger, executor=own)
    results: dict[int, OracleResult] = {}
    setup = WorkerSetup(Labeller, (library_path, config, params, dagger))
    for k, r in executor.map(label_job, jobs, setup=setup):
        results[jobs[k][0]] = r
        if on_result:
            on_result(r)
    return [results[i] for i, _ in jobs]


__all__ = ["LABEL_SEED", "Labeller", "Oracle", "OracleParams", "OracleResult", "label_job", "label_many", "start_state"]
