"""The oracle labels an execution to the knot with the true simulator."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.evaluate import EpisodeConfig
from core.demos.library import DemoLibrary
from core.learning.oracle import Oracle, OracleParams
from tests.core.tiny_library import start_of, tiny_library  # noqa: F401


def test_oracle_labels_one_execution_to_the_knot(tiny_library: DemoLibrary) -> None:  # noqa: F811
    config = EpisodeConfig.for_task("overhand")
    oracle = Oracle(tiny_library, config=config, params=OracleParams(n_candidates=4, max_simulations=6))
    try:
        result = oracle.label(start_of(tiny_library, 1), execution_id=7, seed=1)
    finally:
        oracle.close()
    assert result.found
    run = result.run
    assert [s.action for s in run.steps] == ["demo0-seg01", "demo0-seg02"]
    assert [s.knot_after for s in run.steps] == [False, True]
    assert run.reached_goal and run.source == "oracle" and run.execution_id == 7
    assert result.n_simulations == 2  # phase prior: the right segment first at each state
    assert run.steps[0].candidates[0].segment == "demo0-seg01"


@pytest.mark.slow  # 25 s (the default suite's 15-minute budget)
def test_broadening_passes_reuse_simulations_and_record_candidates_once(tiny_library: DemoLibrary) -> None:  # noqa: F811
    config = EpisodeConfig.for_task("overhand")
    oracle = Oracle(tiny_library, config=config, params=OracleParams(n_candidates=4, max_simulations=6, broaden=(1,)))
    try:
        result = oracle.label(start_of(tiny_library, 1), execution_id=7, seed=1)
    finally:
        oracle.close()
    assert result.found and [s.action for s in result.run.steps] == ["demo0-seg01", "demo0-seg02"]
    assert result.n_simulations == 2  # the first, one-candidate pass finds it
    for step in result.run.steps:
        names = [c.segment for c in step.candidates]
        assert len(names) == len(set(names))


def test_broadening_widths_must_grow_to_n_candidates() -> None:
    assert OracleParams(n_candidates=8, broaden=(2, 4)).widths == (2, 4, 8)
    for bad in [(4, 2), (8,), (0, 2)]:
        with pytest.raises(ValueError, match="broaden"):
            OracleParams(n_candidates=8, broaden=bad)


def test_a_guide_model_orders_the_candidates_by_its_q_values(tiny_library: DemoLibrary) -> None:  # noqa: F811
    from core.benchmark.mdp import MDPParams, observe
    from core.learning.features import FeatureExtractor
    from core.learning.mmqe import MMQEParams
    from core.learning.qmodel import QModel

    ex = FeatureExtractor(tiny_library, "bias_cost")
    weights = np.zeros(ex.n_features)
    last = tiny_library.names[-1]
    weights[ex.feature_names.index(f"bias[{last}]")] = 1.0  # the last segment first, then by cost
    weights[ex.feature_names.index("cost")] = -1e-3
    guide = QModel(weights, ex.feature_names, MMQEParams(), provenance={"features": ex.spec()}).to_json()
    config = EpisodeConfig.for_task("overhand")
    cloud = observe(start_of(tiny_library, 1), MDPParams())
    plain = Oracle(tiny_library, config=config, params=OracleParams(n_candidates=4))
    guided = Oracle(tiny_library, config=config, params=OracleParams(n_candidates=4, guide=guide))
    order = guided.candidates(cloud)
    assert order[0] == len(tiny_library) - 1 and len(order) == 4
    cost_a = ex.costs(cloud)
    rest = [a for a in np.argsort(cost_a, kind="stable") if a != len(tiny_library) - 1][:3]
    assert order[1:] == [int(a) for a in rest]
    assert plain.candidates(cloud) != order
