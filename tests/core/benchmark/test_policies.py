"""Policies choose deterministically; a model trained on the demos' own steps imitates them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams, Transition, observe
from core.benchmark.policies import DecisionContext, Lookahead, NearestNeighbour, Reactive
from core.demos.library import DemoLibrary
from core.learning.features import FeatureExtractor
from core.learning.labels import LabelledRun, LabelledStep, LabelSet
from core.learning.mmqe import MMQEParams
from core.learning.qmodel import QModel
from core.learning.training import TrainConfig, train_model
from tests.core.tiny_library import shifted, start_of, tiny_library  # noqa: F401

CTX = DecisionContext(goal="overhand", step=0, remaining=5)


def demo_labels(library: DemoLibrary) -> LabelSet:
    """The library's own demonstration as one labelled execution (seg00..seg02 tie the knot)."""
    steps = tuple(LabelledStep(library[k].rope_state_l13, observe(start_of(library, k), MDPParams()),
                               library.names[k], k == 2) for k in range(3))
    return LabelSet((LabelledRun(0, "overhand", 0, steps),), (), "overhand")


@pytest.fixture(scope="module")
def model(tiny_library: DemoLibrary) -> QModel:  # noqa: F811
    return train_model(tiny_library, demo_labels(tiny_library), TrainConfig("bias_cost", C=100.0, D=1.0),
                       task="overhand")


def test_nearest_neighbour_is_lowest_cost_and_deterministic(tiny_library: DemoLibrary) -> None:  # noqa: F811
    nn = NearestNeighbour(FeatureExtractor(tiny_library, "bias_cost"))
    for k in range(3):
        state = shifted(start_of(tiny_library, k), 0.03, -0.02)
        cloud = observe(state, MDPParams())
        d1 = nn.choose(state, cloud, context=CTX)
        d2 = NearestNeighbour(FeatureExtractor(tiny_library, "bias_cost")).choose(state, cloud, context=CTX)
        assert d1.action == d2.action == int(np.argmin(nn.extractor.costs(cloud)))
        assert d1.name == tiny_library.names[d1.action]


def test_reactive_ties_go_to_lowest_index(tiny_library: DemoLibrary) -> None:  # noqa: F811
    ex = FeatureExtractor(tiny_library, "bias_cost")
    flat = QModel(np.zeros(ex.n_features), ex.feature_names, MMQEParams())
    state = start_of(tiny_library, 1)
    assert Reactive(flat, ex).choose(state, observe(state, MDPParams()), context=CTX).action == 0


def test_trained_reactive_imitates_the_demo(tiny_library: DemoLibrary, model: QModel) -> None:  # noqa: F811
    from core.benchmark.evaluate import extractor_for_model

    assert model.provenance["fit"]["n_states"] == 3
    policy = Reactive(model, extractor_for_model(QModel.from_json(model.to_json()), tiny_library))
    for k in range(3):
        state = start_of(tiny_library, k)  # the labelled states: the expert's choice wins its margins
        decisions = {policy.choose(state, observe(state, MDPParams()), context=CTX).action for _ in range(2)}
        assert decisions == {k}
        moved = shifted(state, 0.02, 0.01)
        cloud = observe(moved, MDPParams())
        assert len({policy.choose(moved, cloud, context=CTX).action for _ in range(3)}) == 1


@pytest.mark.slow  # 15 s (the default suite's 15-minute budget)
def test_lookahead_stops_at_a_knot_and_reuses_its_simulation(tiny_library: DemoLibrary, model: QModel) -> None:  # noqa: F811
    ex = FeatureExtractor(tiny_library, "bias_cost")
    with Transition(MDPParams()) as transition:
        look = Lookahead(model, ex, transition, width=2, depth=2)
        state = start_of(tiny_library, 2)
        cloud = observe(state, MDPParams())
        d1 = look.choose(state, cloud, context=CTX)
        assert d1.name == "demo0-seg02" and d1.info["value"] == math.inf
        assert d1.outcome is not None and d1.outcome.knot == "overhand"
        assert look.cache.n_simulated == 1
        d2 = look.choose(state, cloud, context=CTX)  # everything cached now
        assert (d2.action, look.cache.n_simulated) == (d1.action, 1)
