"""The search teacher labels the path lookahead takes to the knot, and nothing when it finds none."""

from __future__ import annotations

import pytest

from core.benchmark.evaluate import EpisodeConfig
from core.demos.library import DemoLibrary
from core.learning.search_teacher import SearchTeacher, SearchTeacherParams
from core.learning.training import TrainConfig, train_model
from tests.core.benchmark.test_policies import demo_labels
from tests.core.tiny_library import start_of, tiny_library  # noqa: F401


def test_search_teacher_labels_lookaheads_path_or_a_failure_state(tiny_library: DemoLibrary) -> None:  # noqa: F811
    model = train_model(tiny_library, demo_labels(tiny_library), TrainConfig("bias_cost", C=100.0, D=1.0),
                        task="overhand")
    teacher = SearchTeacher(tiny_library, config=EpisodeConfig.for_task("overhand"),
                            params=SearchTeacherParams(model=model.to_json(), width=2, depth=2))
    try:
        result = teacher.label(start_of(tiny_library, 1), execution_id=4, seed=9)
        again = teacher.label(start_of(tiny_library, 1), execution_id=4, seed=9)
        # one action left, two needed: no path, no labels, and the start is the failure state
        short = teacher.label(start_of(tiny_library, 1), execution_id=5, remaining=1)
    finally:
        teacher.close()
    assert result.found and result.run.reached_goal and result.run.status == "complete"
    assert [s.action for s in result.run.steps] == ["demo0-seg01", "demo0-seg02"]
    assert [s.knot_after for s in result.run.steps] == [False, True]
    assert all(s.labeler == "search teacher" for s in result.run.steps)
    assert (result.run.execution_id, result.run.seed, result.run.failure_states) == (4, 9, ())
    assert [s.action for s in again.run.steps] == [s.action for s in result.run.steps] and again.n_simulations == 0
    assert not short.found and short.run.steps == () and short.run.status == "failed"
    (failure,) = short.run.failure_states
    assert (failure.state_l13 == start_of(tiny_library, 1).to_array()).all() and failure.execution_id == 5


def test_search_teacher_dagger_start_is_where_the_rollout_policy_got_to(tiny_library: DemoLibrary) -> None:  # noqa: F811
    model = train_model(tiny_library, demo_labels(tiny_library), TrainConfig("bias_cost", C=100.0, D=1.0),
                        task="overhand").to_json()
    config = EpisodeConfig.for_task("overhand")
    teacher = SearchTeacher(tiny_library, config=config,
                            params=SearchTeacherParams(model=model, width=2, depth=2, rollout_model=model))
    start = start_of(tiny_library, 1)
    try:
        one_in, left = teacher.policy_start(start, 1)
        result = teacher.label(one_in, execution_id=3, seed=9, remaining=left)
        tied_first = teacher.policy_start(start, 2)  # the policy ties the knot in its second action
    finally:
        teacher.close()
    assert left == config.max_actions - 1 and not (one_in.to_array() == start.to_array()).all()
    assert [s.action for s in result.run.steps] == ["demo0-seg02"] and result.run.reached_goal
    assert tied_first[0] is start and tied_first[1] == config.max_actions
    steps = {teacher.policy_steps(seed) for seed in range(40)}
    assert steps == set(range(1, config.max_actions // 2 + 1)) and teacher.policy_steps(7) == teacher.policy_steps(7)
    with pytest.raises(ValueError, match="needs SearchTeacherParams.rollout_model"):
        SearchTeacher(tiny_library, config=config, params=SearchTeacherParams(model=model)).policy_start(start, 1)


def test_search_teacher_needs_a_model_and_a_positive_beam() -> None:
    with pytest.raises(ValueError, match="needs a Q-model"):
        SearchTeacherParams(model="")
    with pytest.raises(ValueError, match="width >= 1"):
        SearchTeacherParams(model="{}", depth=0)
