"""From labelled runs to a trained MMQE Q-function (features, margins, landmarks, fit).

Index letters: a = action, m = feature, s = labelled state.

``train_model`` featurises every labelled step (``FeatureExtractor.state_features``), computes the
structured margins against the expert's action, featurises the failure states, samples landmarks
(seeded) from the labelled and failure clouds when the feature set uses them, and calls
``core.learning.qmodel.fit_mmqe``. The model's provenance records the extractor spec (``"features"``, from
which ``core.benchmark.evaluate`` rebuilds the extractor), the task, the hyperparameters and the label counts.
Runs whose last step did not tie the knot get only their chain equalities (``reached_goal=False``).

Margins (``TrainConfig.margins``): ``"trajectory"`` is the paper's structured margin (the distance
between warped gripper trajectories, ``FeatureExtractor.margins``). ``"judged"`` also uses what the
expert saw simulated at the state (the step's ``CandidateRecord`` s): a candidate that failed must
lose by at least the state's largest trajectory margin, and a candidate that tied the knot as well
as the committed one is left out of the margin constraints (both were right), so the learner is
pushed where the expert knew a candidate was bad, not towards an arbitrary one of equals.
A step the expert marked unsure (``LabelledStep.unsure``) gets no margin constraints, whatever the
kind, but stays in its run's Bellman chain: its action was executed, only not claimed best.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from core.demos.library import DemoLibrary
from core.learning.features import (
    FeatureExtractor,
    check_feature_set,
    replay_rate_starts,
    sample_landmarks,
    uses_landmarks,
)
from core.learning.labels import LabelledStep, LabelSet
from core.learning.mmqe import FailureState, LabelledExecution, LabelledState, MMQEParams
from core.learning.qmodel import QModel, fit_mmqe

MarginKind = Literal["trajectory", "judged"]


@dataclass(frozen=True)
class TrainConfig:
    feature_set: str = "bias_cost"
    C: float = 100.0
    D: float = 1.0
    n_landmarks: int = 70
    landmark_seed: int = 0
    margins: MarginKind = "trajectory"

    def __post_init__(self) -> None:
        check_feature_set(self.feature_set)
        if self.margins not in ("trajectory", "judged"):
            raise ValueError(f"unknown margins {self.margins!r}; known: trajectory, judged")


def make_extractor(library: DemoLibrary, labels: LabelSet, config: TrainConfig, *,
                   parallel: bool = True) -> FeatureExtractor:
    """The extractor for ``config.feature_set``; landmarks sampled from ``labels``' clouds, replay rates
    the task's shipped ones (``core.learning.replay_rates.shipped_replay_rates``)."""
    landmarks = None
    if uses_landmarks(config.feature_set):
        clouds, names = [], []
        for r in labels.runs:
            for i, s in enumerate(r.steps):
                clouds.append(s.cloud_n3)
                names.append(f"run{r.execution_id}-step{i}")
        for k, f in enumerate(labels.all_failures):
            clouds.append(f.cloud_n3)
            names.append(f"failure{k}")
        landmarks = sample_landmarks(clouds, k=config.n_landmarks, seed=config.landmark_seed, source=names)
    replay_rate_a = None
    starts = replay_rate_starts(config.feature_set)
    if starts is not None:
        from core.learning.replay_rates import shipped_replay_rates

        replay_rate_a = shipped_replay_rates(library.task, starts).centred_for(library)
    return FeatureExtractor(library, config.feature_set, landmarks=landmarks, replay_rate_a=replay_rate_a,
                            parallel=parallel)


def judged_margins(step: LabelledStep, margin_a: np.ndarray, extractor: FeatureExtractor, *,
                   goal: str) -> np.ndarray:
    """``margin_a`` with the expert's verdicts on the step's simulated candidates (module docstring)."""
    out = margin_a.copy()
    a_star = extractor.library.index(step.action)
    failed_margin = float(np.nanmax(margin_a)) if np.any(np.isfinite(margin_a)) else 0.0
    for c in step.candidates:
        if c.segment not in extractor.library.names or c.segment == step.action or c.sim_status != "done":
            continue
        a = extractor.library.index(c.segment)
        if c.failure_cause:
            out[a] = max(out[a], failed_margin)
        elif step.knot_after and c.knot_type == goal:
            out[a] = np.nan
    out[a_star] = 0.0
    return out


def labelled_problem(labels: LabelSet, extractor: FeatureExtractor, *,
                     progress: Callable[[int, int], None] | None = None, margins: MarginKind = "trajectory"
                     ) -> tuple[list[LabelledExecution], list[FailureState]]:
    """MMQE inputs from labels; ``progress(done, total)`` after each state."""
    from core.benchmark.tasks import get_task

    total = labels.n_steps + len(labels.all_failures)
    done = 0
    executions = []
    for r in labels.runs:
        states = []
        for s in r.steps:
            a_star = extractor.library.index(s.action)
            margin_a = extractor.margins(s.cloud_n3, a_star)
            if s.unsure:  # no claim that a* is best; the transition still happened (Bellman chain)
                margin_a = np.where(np.arange(len(margin_a)) == a_star, 0.0, np.nan)
            elif margins == "judged":
                margin_a = judged_margins(s, margin_a, extractor, goal=get_task(r.task).goal)
            states.append(LabelledState(extractor.state_features(s.cloud_n3), a_star, margin_a))
            done += 1
            if progress:
                progress(done, total)
        if states:
            executions.append(LabelledExecution(tuple(states), reached_goal=r.reached_goal))
    failures = []
    for f in labels.all_failures:
        failures.append(FailureState(extractor.state_features(f.cloud_n3)))
        done += 1
        if progress:
            progress(done, total)
    return executions, failures


def train_model(library: DemoLibrary, labels: LabelSet, config: TrainConfig, *, task: str,
                progress: Callable[[int, int], None] | None = None,
                provenance: dict[str, Any] | None = None) -> QModel:
    if not labels.runs:
        raise ValueError("no labelled runs to train on")
    extractor = make_extractor(library, labels, config)
    executions, failures = labelled_problem(labels, extractor, progress=progress, margins=config.margins)
    params = MMQEParams(C=config.C, D=config.D)
    return fit_mmqe(executions, failures, params=params, feature_names=extractor.feature_names,
                    provenance={**(provenance or {}), "task": task, "features": extractor.spec(),
                                "feature_set": config.feature_set, "n_runs": len(labels.runs),
                                "n_steps": labels.n_steps, "n_failure_states": len(labels.all_failures),
                                "landmark_seed": config.landmark_seed, "margins": config.margins})


def subsets(n_runs: int, size: int, *, n_subsets: int = 3, seed: int = 0) -> list[list[int]]:
    """``n_subsets`` random subsets (sorted run indices) of ``size`` runs, seeded (Table II)."""
    rng = np.random.default_rng(seed)
    size = min(size, n_runs)
    return [sorted(int(i) for i in rng.choice(n_runs, size=size, replace=False)) for _ in range(n_subsets)]


__all__ = ["TrainConfig", "labelled_problem", "make_extractor", "subsets", "train_model"]
