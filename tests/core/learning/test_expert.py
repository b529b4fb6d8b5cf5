"""The judging expert simulates the cheapest candidates and labels the best one, judged by rollouts."""

from __future__ import annotations

import math

import pytest

from core.benchmark.evaluate import EpisodeConfig
from core.demos.library import DemoLibrary
from core.learning.expert import Expert, ExpertParams, Judged
from tests.core.tiny_library import start_of, tiny_library  # noqa: F401


def test_expert_labels_the_best_candidate_and_keeps_every_verdict(tiny_library: DemoLibrary) -> None:  # noqa: F811
    config = EpisodeConfig.for_task("overhand")
    expert = Expert(tiny_library, config=config, params=ExpertParams(n_candidates=4, n_rollouts=2))
    try:
        result = expert.label(start_of(tiny_library, 1), execution_id=3, seed=5)
        again = expert.label(start_of(tiny_library, 1), execution_id=3, seed=5)
    finally:
        expert.close()
    assert result.found and result.run.reached_goal and result.run.status == "complete"
    assert [s.action for s in result.run.steps] == ["demo0-seg01", "demo0-seg02"]
    assert [s.action for s in again.run.steps] == [s.action for s in result.run.steps]
    assert again.n_simulations == 0  # every outcome came from the cache: deterministic and reused
    first, last = result.run.steps
    assert len(first.candidates) == 4  # no candidate ties at once: all four judged
    # the first candidate that ties is the label, and no more are simulated after it
    assert 1 <= len(last.candidates) <= 4 and last.candidates[-1].segment == last.action
    for step in result.run.steps:
        assert step.labeler == "expert"
        assert [c.rank for c in step.candidates] == list(range(len(step.candidates)))
        assert all(c.knot_type for c in step.candidates)  # each one simulated, with its verdict


@pytest.mark.slow  # 13 s (the default suite's 15-minute budget)
def test_expert_keeps_no_labels_when_the_knot_is_out_of_reach(tiny_library: DemoLibrary) -> None:  # noqa: F811
    config = EpisodeConfig.for_task("overhand")
    expert = Expert(tiny_library, config=config, params=ExpertParams(n_candidates=1, n_rollouts=0))
    try:  # one action left, two needed: the execution fails and its start becomes a failure state
        result = expert.label(start_of(tiny_library, 1), remaining=1)
    finally:
        expert.close()
    assert not result.found and result.run.steps == () and len(result.run.failure_states) == 1


def _judged(tier: int, to_goal: float, cost: float) -> Judged:
    return Judged(action=0, rank=0, cost=cost, outcome=None, tier=tier, actions_to_goal=to_goal)  # type: ignore[arg-type]


def test_verdict_order_prefers_knots_then_fewer_actions_then_lower_cost() -> None:
    now, later, sooner, cheap, stuck, fails = (_judged(3, 1, 5.0), _judged(2, 3, 1.0), _judged(2, 2, 9.0),
                                               _judged(2, 2, 2.0), _judged(1, math.inf, 0.5), _judged(0, math.inf, 0.1))
    ranked = sorted([fails, stuck, later, sooner, cheap, now], key=lambda j: j.key, reverse=True)
    assert ranked == [now, cheap, sooner, later, stuck, fails]


def test_expert_params_are_checked() -> None:
    with pytest.raises(ValueError):
        ExpertParams(n_candidates=0)


@pytest.mark.slow  # ~2 min: an execution judged twice, once with every candidate and rollout in full
def test_cut_rollouts_and_the_stop_at_a_tie_choose_what_judging_everything_would(
        tiny_library: DemoLibrary) -> None:  # noqa: F811
    """The expert's shortcuts change no label: from each state of an execution, every one of the
    cheapest candidates simulated and the cheapest intermediates rolled out in full picks the same best."""
    from core.benchmark.mdp import observe

    config = EpisodeConfig.for_task("overhand")
    params = ExpertParams(n_candidates=4, n_rollouts=3)
    expert = Expert(tiny_library, config=config, params=params)
    try:
        state = start_of(tiny_library, 0)
        remaining = config.max_actions
        while remaining > 0:
            cloud = observe(state, config.mdp)
            best = max(expert.judge(state, cloud, remaining=remaining), key=lambda j: j.key)
            cost_a = expert.extractor.costs(cloud)
            order = sorted(range(len(cost_a)), key=lambda a: (cost_a[a], a))[: params.n_candidates]
            full, rolled = [], 0
            for rank, a in enumerate(order):
                out = expert._simulate(state, cloud, a)
                tier, to_goal = ((3, 1.0) if out.reached(config.goal) else (0, math.inf) if out.failure
                                 else (1, math.inf))
                if tier == 1 and remaining > 1 and rolled < params.n_rollouts:
                    rolled += 1
                    more = expert.rollout(out, remaining - 1)
                    tier, to_goal = (2, 1.0 + more) if more is not None else (1, math.inf)
                full.append(Judged(a, rank, float(cost_a[a]), out, tier, to_goal))  # type: ignore[arg-type]
            reference = max(full, key=lambda j: j.key)
            assert (best.action, best.tier, best.actions_to_goal) == (reference.action, reference.tier,
                                                                      reference.actions_to_goal)
            if best.tier in (0, 3):
                break
            state, remaining = best.outcome.next_state, remaining - 1
    finally:
        expert.close()
