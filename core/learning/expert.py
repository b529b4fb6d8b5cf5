"""The judging expert: labels the *best* of the K lowest-cost candidates, as the paper's experts did.

Index letters: a = action (library segment), k = candidate (position in registration-cost order).

The paper's experts watched the 10 lowest-cost candidates simulated and chose the best one; the
labeling page shows an expert exactly that. This automatic expert does the same at every state of
an execution:

1. Simulate the ``n_candidates`` lowest cheap-registration-cost candidates (plain cost order, as the
   labeling page lists them), stopping at the first that ties the goal (no later one can be better).
   Each outcome is a *verdict*: it ties the goal (the task's pulled goal test, ``Outcome.reached``), it
   fails (misgrasp, off the table, ...), or it leaves an intermediate rope.
2. Judge the intermediate outcomes by looking further ahead: for the ``n_rollouts`` cheapest of them
   (when actions remain) the *rollout policy* acts greedily from the outcome for the actions left:
   nearest neighbour, or the reactive policy of a model trained on earlier labels (``rollout_model``).
   A rollout that ties the goal in j actions makes the candidate worth j + 1 actions to the knot
   (a costlier candidate's rollout stops where it could no longer need fewer actions).
3. The best candidate: ties now > ties after a rollout (fewer actions first) > intermediate without a
   found knot > failure; ties go to the lower registration cost. The expert commits it and moves on.

An execution ends at the knot, when every candidate failed (the state is recorded as a failure
state), or when the task's actions run out. Each labelled step keeps every simulated candidate
with its verdict (``CandidateRecord``), so training can see which candidates failed. Outcomes are
cached by (state, action): the rollout from the committed candidate is the next state's first
simulation. Deterministic for a start state.

In rounds (``core.learning.oracle_bootstrap.label_bootstrapped``, as ``knotlab label --auto`` runs it),
round 0 rolls out nearest neighbour from the drawn starts; every later round rolls out a bias + cost
model trained on the rounds before and starts DAgger-style (``policy_start``): it runs that reactive
policy from a drawn start and hands the expert the state at which the policy took its last action of
a run that did not tie the knot, with the actions left there, so that the labels cover the states the
policy itself reaches and where it goes wrong.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.benchmark.evaluate import EpisodeConfig, extractor_for_model, run_episode
from core.benchmark.mdp import Outcome, Transition, observe
from core.benchmark.policies import DecisionContext, NearestNeighbour, OutcomeCache, Policy, Reactive
from core.demos.library import DemoLibrary
from core.learning.features import FeatureExtractor
from core.learning.labels import CandidateRecord, FailureRecord, LabelledRun, LabelledStep, pull_verdict_json
from core.learning.oracle import OracleResult
from core.learning.qmodel import QModel
from core.sim.state import RopeState

# How ``knotlab label --auto`` labels unless told otherwise: rounds of 30 executions, each after the
# first judged by (and starting where goes wrong) a bias + cost model trained on the rounds before.
ROUND_SIZE = 30

Tier = Literal[3, 2, 1, 0]
TIER_NAMES: dict[int, str] = {3: "ties", 2: "ties later", 1: "no knot found", 0: "fails"}


@dataclass(frozen=True)
class ExpertParams:
    n_candidates: int = 10  # simulated per state, as the labeling page's auto-simulate default
    n_rollouts: int = 3  # intermediate candidates judged by a rollout (cheapest first)
    rollout_model: str = ""  # QModel JSON: rollouts by its reactive policy; "" = nearest neighbour

    def __post_init__(self) -> None:
        if self.n_candidates < 1 or self.n_rollouts < 0:
            raise ValueError(f"need n_candidates >= 1 and n_rollouts >= 0, got {self.n_candidates}, "
                             f"{self.n_rollouts}")


@dataclass(frozen=True)
class Judged:
    """One simulated candidate and the expert's verdict on it."""

    action: int
    rank: int  # position in registration-cost order
    cost: float
    outcome: Outcome
    tier: Tier
    actions_to_goal: float  # inf unless the candidate ties now (1) or after a rollout

    @property
    def key(self) -> tuple[float, float, float]:
        """Larger is better: tier, then fewer actions to the knot, then lower cost."""
        return (self.tier, -self.actions_to_goal, -self.cost)


class Expert:
    def __init__(self, library: DemoLibrary, *, config: EpisodeConfig, params: ExpertParams | None = None,
                 transition: Transition | None = None, parallel_registration: bool = True) -> None:
        self.library = library
        self.config = config
        self.params = params or ExpertParams()
        self.transition = transition or Transition(config.mdp)
        self.extractor = FeatureExtractor(library, "bias_cost", parallel=parallel_registration)
        self.cache = OutcomeCache(self.transition, library.segments, size=1024)
        self.rollout_policy: Policy = NearestNeighbour(self.extractor)
        if self.params.rollout_model:
            model = QModel.from_json(self.params.rollout_model)
            extractor = extractor_for_model(model, library, parallel=parallel_registration)
            if extractor.spec() == self.extractor.spec():  # the same features: register each state once
                extractor = self.extractor
            self.rollout_policy = Reactive(model, extractor)

    def close(self) -> None:
        self.transition.close()

    def _simulate(self, state: RopeState, cloud_n3: np.ndarray, a: int) -> Outcome:
        return self.cache.get(state, cloud_n3, a)

    def rollout(self, outcome: Outcome, remaining: int, *, within: int | None = None) -> int | None:
        """Actions the rollout policy needs from ``outcome``'s rope to tie the goal with ``remaining``
        actions left (trying only the first ``within`` of them), or None."""
        state, cloud = outcome.next_state, outcome.next_cloud_n3
        for j in range(remaining if within is None else min(within, remaining)):
            decision = self.rollout_policy.choose(state, cloud, context=DecisionContext(
                goal=self.config.goal, step=self.config.max_actions - remaining + j, remaining=remaining - j))
            out = decision.outcome or self._simulate(state, cloud, decision.action)
            if out.reached(self.config.goal):
                return j + 1
            if out.failure is not None:
                return None
            state, cloud = out.next_state, out.next_cloud_n3
        return None

    def judge(self, state: RopeState, cloud_n3: np.ndarray, *, remaining: int) -> list[Judged]:
        """The ``n_candidates`` cheapest candidates, simulated and judged, in cost order, up to the first
        that ties the goal: it is the best (ties now rank first, ties go to the lower cost), so the rest
        would not change the label and are not simulated (nor pulled)."""
        cost_a = self.extractor.costs(cloud_n3)
        order = np.lexsort((np.arange(len(cost_a)), cost_a))[: self.params.n_candidates]
        judged: list[Judged] = []
        rollouts = 0
        best_later = math.inf  # fewest actions to the knot found by a rollout so far
        for rank, a in enumerate(int(a) for a in order):
            out = self._simulate(state, cloud_n3, a)
            tier: Tier
            if out.reached(self.config.goal):
                tier, to_goal = 3, 1.0
            elif out.failure is not None:
                tier, to_goal = 0, math.inf
            else:
                tier, to_goal = 1, math.inf
                if remaining > 1 and rollouts < self.params.n_rollouts:
                    rollouts += 1
                    # A costlier candidate beats the best rollout so far only with fewer actions: its
                    # rollout is cut there (or skipped), which changes no label, only the simulations.
                    within = None if best_later == math.inf else int(best_later) - 2
                    more = self.rollout(out, remaining - 1, within=within) if within != 0 else None
                    if more is not None:
                        tier, to_goal = 2, 1.0 + more
                        best_later = min(best_later, to_goal)
            judged.append(Judged(a, rank, float(cost_a[a]), out, tier, to_goal))
            if tier == 3:
                break
        return judged

    def label(self, start: RopeState, *, execution_id: int = 0, seed: int | None = None,
              remaining: int | None = None) -> OracleResult:
        """Label an execution from ``start`` with ``remaining`` actions (default: the task's budget)."""
        t0 = time.perf_counter()
        sims0 = self.cache.n_simulated
        left = self.config.max_actions if remaining is None else remaining
        state, cloud = start, observe(start, self.config.mdp)
        steps: list[LabelledStep] = []
        failures: list[FailureRecord] = []
        reached = False
        while left > 0:
            judged = self.judge(state, cloud, remaining=left)
            best = max(judged, key=lambda j: j.key)
            if best.tier == 0:  # every candidate failed: a dead end
                failures.append(FailureRecord(state.to_array(), cloud, self.config.task, execution_id, len(steps),
                                              labeler="expert"))
                break
            records = tuple(CandidateRecord(self.library.names[j.action], j.rank, j.cost, "done", j.outcome.knot,
                                            j.outcome.n_crossings, j.outcome.failure or "",
                                            pull_verdict_json(j.outcome.pulled)) for j in judged)
            reached = best.tier == 3
            steps.append(LabelledStep(state.to_array(), cloud, self.library.names[best.action], reached,
                                      candidates=records, labeler="expert"))
            if reached:
                break
            state, cloud = best.outcome.next_state, best.outcome.next_cloud_n3
            left -= 1
        status = "complete" if reached else "failed"
        if not reached:  # labels only from executions that tie the knot, as the oracle's
            if not failures:
                failures.append(FailureRecord(start.to_array(), observe(start, self.config.mdp), self.config.task,
                                              execution_id, 0, labeler="expert"))
            steps = []
        run = LabelledRun(execution_id, self.config.task, seed, tuple(steps), tuple(failures), "oracle", status)
        return OracleResult(run, reached, self.cache.n_simulated - sims0, time.perf_counter() - t0, seed)

    def policy_start(self, start: RopeState, policy: Policy) -> tuple[RopeState, int]:
        """Where ``policy``'s own run from ``start`` went wrong, and the actions left there: the state
        of its last action when the run did not tie the knot (``start`` and the whole budget when it did)."""
        episode = run_episode(policy, start, config=self.config, transition=self.transition)
        if episode.success or not episode.steps:
            return start, self.config.max_actions
        state = start
        for step in episode.steps[:-1]:  # replayed from the cache: the run's states are not stored
            state = self._simulate(state, observe(state, self.config.mdp), self.library.index(step.action)).next_state
        return state, self.config.max_actions - (len(episode.steps) - 1)


__all__ = ["ROUND_SIZE", "TIER_NAMES", "Expert", "ExpertParams", "Judged"]
