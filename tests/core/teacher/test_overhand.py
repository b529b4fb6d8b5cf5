"""The scripted teacher: pure, parametrised step planning and a nominal run that ties the knot."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.tasks import straight_state
from core.knots import find_crossings
from core.sim.world import RopeWorld
from core.teacher import StepError, get_script, run_script
from core.teacher.base import RopeFrame, as_stored, node_at_fraction
from core.teacher.overhand import OverhandScript, loop_with_end_on_top


def test_registry():
    s = get_script("overhand")
    assert isinstance(s, OverhandScript) and s.n_steps == 3 and s.goal == "overhand"
    with pytest.raises(ValueError, match="no scripted teacher"):
        get_script("bowline")


def test_rope_frame_round_trip():
    nodes = straight_state(OverhandScript.rope, centre_xy=(0.05, -0.02), angle=0.1).nodes()
    f = RopeFrame(nodes)
    p = f.to_world((0.1, 0.2), 0.03)
    assert np.allclose(f.to_local(p), (0.1, 0.2))
    assert abs(f.angle - 0.1) < 1e-9
    assert node_at_fraction(nodes, 0.5) == len(nodes) // 2


def test_plan_is_pure_and_parametrised():
    script = get_script("overhand")
    nodes = straight_state(script.rope).nodes()
    a = script.sample_params(np.random.default_rng(1))
    b = script.sample_params(np.random.default_rng(2))
    assert a == script.sample_params(np.random.default_rng(1)) and a != b
    t1, t2 = script.plan(0, nodes, a), script.plan(0, nodes, a)
    assert np.array_equal(t1.l.hmat_t44, t2.l.hmat_t44) and np.array_equal(t1.r.opening_t, t2.r.opening_t)
    tb = script.plan(0, nodes, b)
    assert len(tb) != len(t1) or not np.allclose(tb.r.hmat_t44, t1.r.hmat_t44)
    stored = as_stored(t1)
    assert np.array_equal(stored.l.hmat_t44, t1.l.hmat_t44.astype(np.float32).astype(np.float64))
    with pytest.raises(StepError):
        script.plan(1, nodes, a)  # no loop to pass the end through
    with pytest.raises(ValueError):
        script.plan_checked(3, nodes, a)


def test_nominal_overhand_from_straight_rope_ties_the_knot():
    script = get_script("overhand")
    with RopeWorld(script.rope) as world:
        run = run_script(script, script.default_params(), straight_state(script.rope), world)
    assert run.success, run.error
    assert [r.step for r in run.records] == [0, 1, 2]
    first = run.records[0].outcome.next_state.nodes()
    assert loop_with_end_on_top(first) and len(find_crossings(first)) == 1
    assert run.final_knot == "overhand"
    for r in run.records:  # each step starts from where the previous one ended
        assert r.outcome.failure is None
    assert run.records[1].start_state.equals(run.records[0].outcome.next_state)
