"""Labelling in rounds, each round guided by a Q-model trained on the rounds before (the bootstrapped
oracle, and the judging expert's and the search teacher's DAgger-style rounds).

Executions 0..n-1 are labelled in rounds of ``every``: round 0 with the plain oracle (candidates in
registration-cost order), round r with the oracle guided (``OracleParams.guide``) by a bias + cost
MMQE model (``GUIDE_TRAINING``) fitted to the labels of executions below ``r * every``. The oracle
thereby learns, as a human labeller does, which demonstrations work from where, and spends its
simulations on them first. On the figure-eight (rounds of 30, budget 20; its default) it labels 130
executions in 65 min instead of 90, with as many knots, and on the holdout states their policies are
no worse (docs/results/README.md).

Deterministic: the executions of a round depend only on their starts and on the labels of earlier
rounds, so a resumed run (``kept``) retrains the same guides and labels the same executions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

from core.benchmark.evaluate import EpisodeConfig
from core.demos.library import read_library
from core.learning.labels import LabelSet
from core.learning.oracle import LabelerParams, OracleParams, OracleResult, label_many
from core.learning.training import TrainConfig, train_model
from core.parallel.executor import Executor

if TYPE_CHECKING:
    from core.learning.expert import ExpertParams
    from core.learning.search_teacher import SearchTeacherParams

GUIDE_TRAINING = TrainConfig(feature_set="bias_cost", C=100.0, D=1.0)


def rounds(n: int, every: int) -> list[range]:
    """The execution ids of each round: [0, every), [every, 2 every), ... up to n."""
    if every < 1:
        raise ValueError(f"a bootstrap round needs >= 1 execution, got {every}")
    return [range(start, min(start + every, n)) for start in range(0, n, every)]


def labels_below(labels: LabelSet, stop: int) -> LabelSet:
    """The runs and loose failure states of executions below ``stop``, in execution order."""
    runs = sorted((r for r in labels.runs if r.execution_id < stop), key=lambda r: r.execution_id)
    loose = sorted((f for f in labels.failures if f.execution_id is not None and f.execution_id < stop),
                   key=lambda f: f.execution_id or 0)
    return LabelSet(tuple(runs), tuple(loose), labels.task_filter)


def train_guide(library_path: str, labels: LabelSet, *, task: str) -> str:
    """QModel JSON fitted to ``labels`` with ``GUIDE_TRAINING``; "" (no guide) when no run reached the knot."""
    if not labels.runs:
        return ""
    model = train_model(read_library(library_path), labels, GUIDE_TRAINING, task=task,
                        provenance={"library": library_path, "trained_for": "oracle guide"})
    return model.to_json()


def label_bootstrapped(library_path: str, config: EpisodeConfig, *, n: int, every: int, seed: int,
                       params: OracleParams | ExpertParams | SearchTeacherParams, kept: LabelSet, n_workers: int = 1,
                       executor: Executor | None = None,
                       on_round: Callable[[int, range, bool], None] | None = None,
                       on_result: Callable[[OracleResult], None] | None = None) -> list[OracleResult]:
    """Label executions 0..n-1 not already in ``kept`` (a file being resumed) in rounds (module doc).

    The model of the rounds before guides the oracle (``OracleParams.guide``) or, for the judging
    expert (``ExpertParams``), judges its rollouts and picks where each execution starts
    (``label_many(dagger=True)``); for the search teacher (``SearchTeacherParams``) its reactive
    policy takes the first actions of each execution (``SearchTeacher.policy_start``).
    ``on_round(index, executions, guided)`` is called before each round that has work left.
    ``executor``: as ``label_many``'s (default: a local pool of ``n_workers``)."""
    from core.learning.expert import ExpertParams
    from core.learning.search_teacher import SearchTeacherParams

    done = {r.execution_id for r in kept.runs} | {f.execution_id for f in kept.failures
                                                 if f.execution_id is not None}
    results: list[OracleResult] = []
    for index, ids in enumerate(rounds(n, every)):
        if all(i in done for i in ids):
            continue
        so_far = LabelSet(
            (*kept.runs, *(r.run for r in results if r.found)),
            (*kept.failures, *(f for r in results if not r.found for f in r.run.failure_states)), config.task)
        guide = train_guide(library_path, labels_below(so_far, ids.start), task=config.task)
        if on_round:
            on_round(index, ids, bool(guide))
        guided: LabelerParams
        if isinstance(params, ExpertParams):
            guided, dagger = replace(params, rollout_model=guide), bool(guide)
        elif isinstance(params, SearchTeacherParams):
            guided, dagger = replace(params, rollout_model=guide), False  # (the teacher's own DAgger start)
        else:
            guided, dagger = replace(params, guide=guide), False
        results += label_many(library_path, config, n=ids.stop, seed=seed, params=guided, n_workers=n_workers,
                              skip=set(range(ids.start)) | done, on_result=on_result, dagger=dagger,
                              executor=executor)
    return results


__all__ = ["GUIDE_TRAINING", "label_bootstrapped", "labels_below", "rounds", "train_guide"]
