"""The search teacher: labels the path the lookahead policy takes to the knot.

Index letters: a = action (library segment).

The judging expert (``core.learning.expert``) reaches the knot in about 70% of its overhand executions,
the lookahead policy (beam search with a learnt value, ``core.benchmark.policies.Lookahead``) in
about 94% of the evaluation states (docs/results/learning.md). A reactive policy cannot learn more
than its teacher shows it, so this teacher labels what lookahead does: from a start it runs
lookahead (``width`` x ``depth``, Q-function ``model``) for the actions left and, when the run ties the
goal, labels every state on the way with lookahead's choice there. At each state that choice is the
candidate with the best backed-up value of a search over several actions ahead, which is how the
paper's experts judged the simulated candidates (by what could follow them), not which one is cheapest.

A run that does not tie the knot gives no labels and its start becomes a failure state, as the
oracle's and the expert's. Deterministic for a start state and a model.

DAgger-style rounds (``rollout_model``; ``core.learning.oracle_bootstrap`` runs them): the labels of
drawn starts cover the teacher's own path, and a reactive policy trained on them often leaves that
path in its first actions, where no label is (docs/results/learning.md). With a rollout model the teacher
first lets that model's reactive policy act for ``policy_steps`` actions from the start (1 to half the
task's budget, drawn per execution) and labels its path from where the policy got to, with the
actions left; when the policy's next action fails there, that state is where the teacher starts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from core.benchmark.evaluate import EpisodeConfig, extractor_for_model
from core.benchmark.mdp import Outcome, Transition, observe
from core.benchmark.policies import DecisionContext, Lookahead, Reactive
from core.demos.library import DemoLibrary
from core.learning.labels import FailureRecord, LabelledRun, LabelledStep
from core.learning.oracle import OracleResult
from core.learning.qmodel import QModel
from core.sim.state import RopeState

LABELER = "search teacher"  # the labeler attribute of its steps and failure states


@dataclass(frozen=True)
class SearchTeacherParams:
    model: str  # QModel JSON text (e.g. bias + cost + landmarks, C 100, D 100: Table I's lookahead)
    width: int = 3
    depth: int = 3
    rollout_model: str = ""  # QModel JSON: start where its reactive policy has taken a few actions

    def __post_init__(self) -> None:
        if not self.model:
            raise ValueError("the search teacher needs a Q-model (its lookahead's value function)")
        if self.width < 1 or self.depth < 1:
            raise ValueError(f"need width >= 1 and depth >= 1, got {self.width}, {self.depth}")


@dataclass(frozen=True, eq=False)
class PathStep:
    state: RopeState
    cloud_n3: np.ndarray
    action: int
    outcome: Outcome


class SearchTeacher:
    def __init__(self, library: DemoLibrary, *, config: EpisodeConfig, params: SearchTeacherParams,
                 transition: Transition | None = None, parallel_registration: bool = True) -> None:
        self.library = library
        self.config = config
        self.params = params
        self.transition = transition or Transition(config.mdp)
        model = QModel.from_json(params.model)
        extractor = extractor_for_model(model, library, parallel=parallel_registration)
        self.lookahead = Lookahead(model, extractor, self.transition, width=params.width, depth=params.depth)
        self.cache = self.lookahead.cache
        self.rollout_policy: Reactive | None = None
        if params.rollout_model:
            rollout = QModel.from_json(params.rollout_model)
            self.rollout_policy = Reactive(rollout, extractor_for_model(rollout, library,
                                                                       parallel=parallel_registration))

    def close(self) -> None:
        self.transition.close()

    def path(self, start: RopeState, cloud_n3: np.ndarray, *, remaining: int) -> list[PathStep] | None:
        """Lookahead's steps from ``start`` to the goal within ``remaining`` actions, or None."""
        state, cloud = start, cloud_n3
        steps: list[PathStep] = []
        for j in range(remaining):
            decision = self.lookahead.choose(state, cloud, context=DecisionContext(
                goal=self.config.goal, step=self.config.max_actions - remaining + j, remaining=remaining - j))
            out = decision.outcome or self.cache.get(state, cloud, decision.action)
            steps.append(PathStep(state, cloud, decision.action, out))
            if out.reached(self.config.goal):
                return steps
            if out.failure is not None:
                return None
            state, cloud = out.next_state, out.next_cloud_n3
        return None

    def policy_steps(self, draw_seed: int) -> int:
        """How many actions the rollout policy takes before the teacher labels (1 to half the budget)."""
        return int(np.random.default_rng([draw_seed, 1]).integers(1, max(1, self.config.max_actions // 2) + 1))

    def policy_start(self, start: RopeState, steps: int) -> tuple[RopeState, int]:
        """Where the rollout policy's run from ``start`` is after ``steps`` actions, and the actions left
        there: the state before an action that fails, ``start`` itself when the run ties the knot first."""
        if self.rollout_policy is None:
            raise ValueError("policy_start needs SearchTeacherParams.rollout_model")
        steps = min(steps, self.config.max_actions - 1)  # at least one action is left to label
        state, cloud = start, observe(start, self.config.mdp)
        for j in range(steps):
            decision = self.rollout_policy.choose(state, cloud, context=DecisionContext(
                goal=self.config.goal, step=j, remaining=self.config.max_actions - j))
            out = self.cache.get(state, cloud, decision.action)
            if out.reached(self.config.goal):
                return start, self.config.max_actions
            if out.failure is not None:
                return state, self.config.max_actions - j
            state, cloud = out.next_state, out.next_cloud_n3
        return state, self.config.max_actions - steps

    def label(self, start: RopeState, *, execution_id: int = 0, seed: int | None = None,
              remaining: int | None = None) -> OracleResult:
        """Label an execution from ``start`` with ``remaining`` actions (default: the task's budget)."""
        t0 = time.perf_counter()
        sims0 = self.cache.n_simulated
        cloud = observe(start, self.config.mdp)
        found = self.path(start, cloud, remaining=self.config.max_actions if remaining is None else remaining)
        steps = [LabelledStep(s.state.to_array(), s.cloud_n3, self.library.names[s.action],
                              s.outcome.reached(self.config.goal), labeler=LABELER) for s in found or ()]
        failures = () if found else (FailureRecord(start.to_array(), cloud, self.config.task, execution_id, 0,
                                                   labeler=LABELER),)
        run = LabelledRun(execution_id, self.config.task, seed, tuple(steps), failures, "oracle",
                          "complete" if found else "failed")
        return OracleResult(run, found is not None, self.cache.n_simulated - sims0, time.perf_counter() - t0, seed)


__all__ = ["PathStep", "SearchTeacher", "SearchTeacherParams"]
