"""The transition's goal test: a loose goal knot is pull-tested in the same world; ``reached`` uses
the pulled verdict. Episode records keep both verdicts; old records read as loose only."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.benchmark.evaluate import EpisodeConfig, EpisodeResult, EvaluationResult, StepRecord
from core.benchmark.mdp import MDPParams, execute_trajectory
from core.benchmark.tasks import TASKS, get_task
from core.datasets import data_path
from core.demos.library import read_library
from core.sim.pull import DEFAULT_PULL, PullVerdict
from core.sim.state import RopeState
from core.sim.world import RopeWorld

PASSED = PullVerdict("overhand", "overhand", "overhand", 0.2, 0.2, False, 0, 0.002, None, 3)
REJECTED = dataclasses.replace(PASSED, knot_over="unknot", knot_under="unknot", n_crossings=1)


@pytest.fixture(scope="module")
def last_step():
    """State and trajectory of the step that ties shipped overhand demonstration 0."""
    spec = TASKS["overhand"]
    lib = read_library(data_path(spec.library_file))
    seg = max((s for s in lib if s.kind == "demo" and s.demo == 0), key=lambda s: s.step)
    return RopeState.from_array(seg.rope_state_l13, link_length=spec.rope.link_length), seg.trajectory


def test_the_task_goal_is_pull_tested_and_reached_only_through_the_pull(last_step) -> None:
    state, traj = last_step
    config = EpisodeConfig.for_task("overhand")
    assert config.mdp.goal == "overhand" and config.mdp.pull == get_task("overhand").pull == DEFAULT_PULL
    with RopeWorld(config.mdp.rope) as world:
        out = execute_trajectory(world, state, traj, params=config.mdp, action="demo0-seg02")
        assert out.failure is None and out.knot == "overhand"
        assert out.pulled is not None and out.pulled.passed and out.pulled.goal == "overhand"
        assert out.reached("overhand") and not out.reached("figure_eight")
        assert world.state().equals(out.next_state)  # the pull is a check: the world is back at the knot
        assert out.summary()["pulled"] == out.pulled.to_dict()
        unpulled = execute_trajectory(world, state, traj, params=MDPParams(pull=None), action="demo0-seg02")
        assert unpulled.pulled is None and unpulled.knot == "overhand"
        assert unpulled.loosely_reached("overhand") and not unpulled.reached("overhand")
        assert np.array_equal(unpulled.next_state.to_array(), out.next_state.to_array())
        other_goal = execute_trajectory(world, state, traj, params=MDPParams(goal="figure_eight"), action="x")
        assert other_goal.pulled is None  # an overhand knot is no figure-eight: nothing to pull


def test_mdp_pulls_the_goal_knot_or_any_goal_knot() -> None:
    assert MDPParams(goal="overhand").pulls("overhand") and not MDPParams(goal="overhand").pulls("figure_eight")
    assert MDPParams().pulls("overhand") and MDPParams().pulls("figure_eight")
    assert not MDPParams().pulls("unknot") and not MDPParams().pulls("other")
    assert not MDPParams(pull=None).pulls("overhand")


def test_reached_needs_a_passed_pull_of_that_goal(last_step) -> None:
    state, _ = last_step
    from core.benchmark.mdp import Outcome

    loose = Outcome("a", state, np.zeros((0, 3)), "overhand", 3, None, 0.1, 1.0)
    assert loose.loosely_reached("overhand") and not loose.reached("overhand")
    assert dataclasses.replace(loose, pulled=PASSED).reached("overhand")
    assert not dataclasses.replace(loose, pulled=REJECTED).reached("overhand")
    assert not dataclasses.replace(loose, pulled=PASSED, failure="misgrasp").reached("overhand")
    assert not dataclasses.replace(loose, pulled=dataclasses.replace(PASSED, goal="figure_eight")).reached("overhand")


def test_episode_records_keep_both_verdicts_and_old_records_read_as_loose() -> None:
    steps = (StepRecord("demo1-seg02", "overhand", 3, None, 0.4, 0.1, False, REJECTED),
             StepRecord("demo2-seg02", "overhand", 3, None, float("nan"), 0.1, False, PASSED))
    episode = EpisodeResult(3, ("demo1-seg02", "demo2-seg02"), True, None, "overhand", 9.0, steps,
                            loose_success=True)
    d = episode.to_dict()
    assert d["judged_by"] == "pull" and d["loose_success"] is True
    assert d["steps"][0]["pulled"]["passed"] is False and d["steps"][1]["registration_cost"] is None
    back = EpisodeResult.from_dict(d)
    assert back.steps[0].pulled == REJECTED and back.steps[1].pulled == PASSED and back.judged_by == "pull"
    assert np.isnan(back.steps[1].registration_cost)
    # an episode file from before the pull test: no pulled verdicts, success was the loose verdict
    old = {k: v for k, v in d.items() if k not in ("loose_success", "judged_by")}
    old["steps"] = [{k: v for k, v in s.items() if k != "pulled"} for s in d["steps"]]
    legacy = EpisodeResult.from_dict(old)
    assert legacy.judged_by == "loose" and legacy.success and legacy.loose_success
    assert all(s.pulled is None for s in legacy.steps)
    rejected = dataclasses.replace(episode, success=False, failure="step_limit")
    result = EvaluationResult({"kind": "nn"}, "overhand", "eval", (episode, rejected), 1.0)
    summary = result.to_dict()
    assert summary["summary"]["successes"] == 1 and summary["loose_summary"]["successes"] == 2
    assert summary["judged_by"] == "pull"
    assert EvaluationResult.from_dict({**summary, "episodes": [old]}).judged_by == "loose"
