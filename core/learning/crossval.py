"""How a Q-function trained on some labelled executions chooses at the labelled states of the others.

Index letters: a = action (library segment), m = feature, k = fold.

No simulation: at each held-out labelled step, the model's pick (argmax Q over the whole library) is
compared with what the labeler saw simulated there (the step's ``CandidateRecord`` s):

- ``agrees``: the pick is the committed action;
- ``known_failure``: the pick was simulated at that state and failed (misgrasp, infeasible, ...);
- ``known_goal``: the pick was simulated and tied the goal knot (its loose verdict);
- ``unseen``: the pick was not among the simulated candidates (its outcome is unknown).

Nearest neighbour's pick (the rank-0 candidate, or the lowest cheap registration cost where a step kept
no candidates) is scored the same way, so each row has its baseline. Folds split executions, never
steps of one execution, so no held-out state is a later step of a training execution. This is a cheap
screen for feature sets and hyperparameters; the decision between them is the holdout evaluation's
(``knotlab study``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core.demos.library import DemoLibrary
from core.learning.features import uses_landmarks
from core.learning.labels import LabelledStep, LabelSet
from core.learning.mmqe import MMQEParams
from core.learning.qmodel import fit_mmqe
from core.learning.training import TrainConfig, labelled_problem, make_extractor


@dataclass(frozen=True)
class PickCounts:
    """How one chooser's picks at ``n`` held-out steps compare with what the labeler saw there."""

    n: int = 0
    agrees: int = 0
    known_failure: int = 0
    known_goal: int = 0
    unseen: int = 0

    def add(self, other: PickCounts) -> PickCounts:
        return PickCounts(*(a + b for a, b in zip(self.counts(), other.counts(), strict=True)))

    def counts(self) -> tuple[int, int, int, int, int]:
        return self.n, self.agrees, self.known_failure, self.known_goal, self.unseen


@dataclass(frozen=True)
class CrossValidation:
    model: PickCounts
    nearest_neighbour: PickCounts
    folds: int


def score_pick(step: LabelledStep, pick: str, *, goal: str) -> PickCounts:
    """``pick`` (a segment name) at ``step``, counted as in the module docstring."""
    seen = {c.segment: c for c in step.candidates if c.sim_status == "done"}
    candidate = seen.get(pick)
    return PickCounts(
        n=1, agrees=int(pick == step.action),
        known_failure=int(candidate is not None and bool(candidate.failure_cause)),
        known_goal=int(candidate is not None and not candidate.failure_cause and candidate.knot_type == goal),
        unseen=int(candidate is None),
    )


def nearest_neighbour_pick(step: LabelledStep) -> str | None:
    """The lowest-cost candidate the labeler was shown (None: the step kept no candidates)."""
    ranked = sorted(step.candidates, key=lambda c: c.rank)
    return ranked[0].segment if ranked else None


def fold_of_runs(n_runs: int, folds: int, *, seed: int = 0) -> np.ndarray:
    """Fold index (n_runs,) of each run: a seeded permutation dealt round-robin."""
    if folds < 2 or folds > n_runs:
        raise ValueError(f"folds must be between 2 and the number of runs ({n_runs}), got {folds}")
    fold_r = np.empty(n_runs, dtype=np.int64)
    fold_r[np.random.default_rng(seed).permutation(n_runs)] = np.arange(n_runs) % folds
    return fold_r


def pick_among_cheapest(q_a: np.ndarray, cost_a: np.ndarray, among: int | None) -> int:
    """argmax of ``q_a`` over the ``among`` lowest-cost actions (None: over all; ties: lowest index)."""
    if among is None:
        return int(np.argmax(q_a))
    allowed_a = np.argsort(cost_a, kind="stable")[:among]
    q_allowed = q_a[allowed_a]
    return int(allowed_a[q_allowed == q_allowed.max()].min())


def cross_validate(library: DemoLibrary, labels: LabelSet, config: TrainConfig, *, goal: str, folds: int = 5,
                   seed: int = 0, among: int | None = None,
                   progress: Callable[[int, int], None] | None = None) -> CrossValidation:
    """k-fold cross-validation by execution of ``config`` on ``labels``. ``among``: the model picks among
    that many lowest-cost actions only (the labeler's K), else among all. Feature sets with landmarks
    draw them per fold from the training clouds (so no held-out state is a landmark) and featurise
    every fold anew; the others featurise once."""
    runs = [r for r in labels.runs if r.steps]
    fold_r = fold_of_runs(len(runs), folds, seed=seed)
    run_fold = {id(r): int(fold_r[i]) for i, r in enumerate(runs)}
    # A failure state trains in the folds its run is not tested in (runs without steps: in all).
    failure_fold = [run_fold.get(id(r), -1) for r in labels.runs for _ in r.failure_states]
    failure_fold += [-1] * len(labels.failures)
    per_fold = uses_landmarks(config.feature_set)
    if not per_fold:
        extractor = make_extractor(library, labels, config)
        executions, failures = labelled_problem(labels, extractor, margins=config.margins)
    model_counts, nn_counts = PickCounts(), PickCounts()
    for k in range(folds):
        if per_fold:
            training = LabelSet(tuple(r for r in labels.runs if run_fold.get(id(r), -1) != k), labels.failures,
                                labels.task_filter)
            extractor = make_extractor(library, training, config)
            executions, failures = labelled_problem(labels, extractor, margins=config.margins)
        cost_column = extractor.feature_names.index("cost")
        train = [r for r in range(len(runs)) if fold_r[r] != k]
        fitted = fit_mmqe([executions[r] for r in train],
                          [f for f, fold in zip(failures, failure_fold, strict=True) if fold != k],
                          params=MMQEParams(C=config.C, D=config.D), feature_names=extractor.feature_names)
        for r in np.flatnonzero(fold_r == k):
            for step, state in zip(runs[r].steps, executions[r].states, strict=True):
                if step.unsure:
                    continue  # the labeler did not claim a best action there: nothing to agree with
                cost_a = state.phi_am[:, cost_column]
                pick = library.names[pick_among_cheapest(fitted.q_values(state.phi_am), cost_a, among)]
                model_counts = model_counts.add(score_pick(step, pick, goal=goal))
                # a step without candidates (the search teacher's): the lowest cost, as nearest neighbour
                nn_pick = nearest_neighbour_pick(step) or library.names[int(np.argmin(cost_a))]
                nn_counts = nn_counts.add(score_pick(step, nn_pick, goal=goal))
        if progress:
            progress(k + 1, folds)
    return CrossValidation(model=model_counts, nearest_neighbour=nn_counts, folds=folds)


__all__ = ["CrossValidation", "PickCounts", "cross_validate", "fold_of_runs", "nearest_neighbour_pick", "score_pick"]
