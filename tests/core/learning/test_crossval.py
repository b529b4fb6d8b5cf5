"""Cross-validation of Q-functions on labelled executions (core/learning/crossval.py)."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams, observe
from core.demos.library import DemoLibrary
from core.learning.crossval import cross_validate, fold_of_runs, pick_among_cheapest, score_pick
from core.learning.labels import CandidateRecord, LabelledRun, LabelledStep, LabelSet
from core.learning.training import TrainConfig
from tests.core.tiny_library import shifted, start_of, tiny_library  # noqa: F401


def _step(library: DemoLibrary, k: int, action: str, dx: float = 0.0) -> LabelledStep:
    state = shifted(start_of(library, k), dx, 0.0)
    names = library.names
    return LabelledStep(state.to_array(), observe(state, MDPParams()), action, True, candidates=(
        CandidateRecord(names[0], 0, 1.0, "done", "unknot", 0, "misgrasp"),
        CandidateRecord(names[1], 1, 2.0, "done", "overhand", 3, ""),
        CandidateRecord(names[2], 2, 3.0, "done", "unknot", 1, ""),
        CandidateRecord(names[3], 3, 4.0, "pending"),
    ))


def test_a_pick_is_scored_by_what_the_labeler_saw_simulated(tiny_library: DemoLibrary) -> None:  # noqa: F811
    names = tiny_library.names
    step = _step(tiny_library, 0, names[1])
    assert score_pick(step, names[1], goal="overhand").counts() == (1, 1, 0, 1, 0)
    assert score_pick(step, names[0], goal="overhand").counts() == (1, 0, 1, 0, 0)
    assert score_pick(step, names[2], goal="overhand").counts() == (1, 0, 0, 0, 0)
    assert score_pick(step, names[3], goal="overhand").counts() == (1, 0, 0, 0, 1)  # pending: not simulated


def test_the_pick_among_the_cheapest_ignores_costlier_actions() -> None:
    q_a = np.array([0.0, 5.0, 1.0, 1.0])
    cost_a = np.array([0.1, 0.9, 0.2, 0.3])
    assert pick_among_cheapest(q_a, cost_a, None) == 1
    assert pick_among_cheapest(q_a, cost_a, 3) == 2  # action 1 is the costliest; 2 and 3 tie: lowest index
    assert pick_among_cheapest(q_a, cost_a, 1) == 0


def test_folds_split_runs_evenly_and_reproducibly() -> None:
    fold_r = fold_of_runs(11, 3, seed=4)
    assert sorted(np.bincount(fold_r)) == [3, 4, 4]
    assert np.array_equal(fold_r, fold_of_runs(11, 3, seed=4))
    assert not np.array_equal(fold_r, fold_of_runs(11, 3, seed=5))
    with pytest.raises(ValueError, match="folds"):
        fold_of_runs(2, 3)


def test_every_held_out_step_is_scored_once(tiny_library: DemoLibrary) -> None:  # noqa: F811
    names = tiny_library.names
    runs = tuple(
        LabelledRun(execution_id=i, task="overhand", seed=i,
                    steps=(_step(tiny_library, i % 3, names[i % 3], 0.01 * i),))
        for i in range(6)
    )
    cv = cross_validate(tiny_library, LabelSet(runs), TrainConfig(feature_set="bias_cost"), goal="overhand", folds=3)
    assert cv.model.n == cv.nearest_neighbour.n == 6
    # Nearest neighbour's pick is the rank-0 candidate (names[0]): it agrees where that was the label.
    assert cv.nearest_neighbour.counts() == (6, 2, 6, 0, 0)


@pytest.mark.parametrize("feature_set", ["bias_cost_landmarks", "bias_cost_action_landmarks"])
def test_landmarks_come_from_the_training_folds_only(tiny_library: DemoLibrary, feature_set: str,  # noqa: F811
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import core.learning.crossval as crossval

    names = tiny_library.names
    runs = tuple(
        LabelledRun(execution_id=i, task="overhand", seed=i,
                    steps=(_step(tiny_library, i % 3, names[i % 3], 0.01 * i),))
        for i in range(6)
    )
    drawn_from: list[set[int]] = []
    real = crossval.make_extractor

    def spy(library, labels, config):  # type: ignore[no-untyped-def]
        drawn_from.append({r.execution_id for r in labels.runs})
        return real(library, labels, config)

    monkeypatch.setattr(crossval, "make_extractor", spy)
    config = TrainConfig(feature_set=feature_set, n_landmarks=3)
    cv = cross_validate(tiny_library, LabelSet(runs), config, goal="overhand", folds=3)
    assert cv.model.n == 6
    fold_r = fold_of_runs(6, 3, seed=0)
    assert drawn_from == [{i for i in range(6) if fold_r[i] != k} for k in range(3)]
