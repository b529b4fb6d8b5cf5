"""Judged margins: the expert's verdicts on simulated candidates enter the structured margin."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams, observe
from core.demos.library import DemoLibrary
from core.learning.features import FeatureExtractor
from core.learning.labels import CandidateRecord, LabelledRun, LabelledStep, LabelSet
from core.learning.training import TrainConfig, judged_margins, labelled_problem
from tests.core.tiny_library import start_of, tiny_library  # noqa: F401


def test_failed_candidates_must_lose_by_more_and_equal_knots_are_left_out(tiny_library: DemoLibrary) -> None:  # noqa: F811
    state = start_of(tiny_library, 2)
    cloud = observe(state, MDPParams())
    ex = FeatureExtractor(tiny_library, "bias_cost")
    names = tiny_library.names
    a_star = 2
    trajectory = ex.margins(cloud, a_star)
    step = LabelledStep(state.to_array(), cloud, names[a_star], True, candidates=(
        CandidateRecord(names[a_star], 0, 1.0, "done", "overhand", 3, ""),
        CandidateRecord(names[0], 1, 2.0, "done", "unknot", 0, "misgrasp"),
        CandidateRecord(names[3], 2, 3.0, "done", "overhand", 3, ""),
        CandidateRecord(names[1], 3, 4.0, "pending"),  # not simulated: keeps its trajectory margin
    ))
    judged = judged_margins(step, trajectory, ex, goal="overhand")
    assert judged[a_star] == 0.0
    assert judged[0] == pytest.approx(max(trajectory[0], float(np.nanmax(trajectory))))
    assert np.isnan(judged[3])
    assert judged[1] == trajectory[1]
    assert np.isfinite(trajectory).all()  # the input is not modified


def test_margin_kind_is_checked() -> None:
    with pytest.raises(ValueError, match="margins"):
        TrainConfig(margins="loud")  # type: ignore[arg-type]


def test_an_unsure_step_sets_no_margins_but_stays_in_its_chain(tiny_library: DemoLibrary) -> None:  # noqa: F811
    ex = FeatureExtractor(tiny_library, "bias_cost")
    names = tiny_library.names
    steps = []
    for k, unsure in ((0, False), (1, True)):
        state = start_of(tiny_library, k)
        steps.append(LabelledStep(state.to_array(), observe(state, MDPParams()), names[k], k == 1, unsure=unsure))
    executions, _ = labelled_problem(LabelSet((LabelledRun(0, "overhand", 1, tuple(steps)),), (), "overhand"), ex)
    sure_state, unsure_state = executions[0].states
    assert np.isfinite(sure_state.margin_a).sum() == len(names)  # the expert's action beats every other
    assert unsure_state.margin_a[1] == 0.0 and np.isnan(np.delete(unsure_state.margin_a, 1)).all()
    assert unsure_state.a_star == 1 and executions[0].reached_goal  # still a step of the run to the knot
