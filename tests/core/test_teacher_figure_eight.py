"""The figure-eight scripted teacher: planning is pure, deterministic and gives valid trajectories.

The recipe does not tie the knot in the simulator yet (see core/teacher/figure_eight.py), so there is
no end-to-end tying test here; the simulator test only checks that the first step executes cleanly.
"""

from __future__ import annotations

import numpy as np
import pytest

from core.knots import find_crossings
from core.sim.params import FIGURE_EIGHT_ROPE
from core.sim.state import straight_nodes
from core.teacher import get_script
from core.teacher.base import StepError
from core.teacher.figure_eight import NOMINAL, FigureEightParams, FigureEightScript, thread
from core.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN

ROPE = FIGURE_EIGHT_ROPE


def _straight() -> np.ndarray:
    return straight_nodes(n_links=ROPE.n_links, link_length=ROPE.link_length, radius=ROPE.radius)


def _looped() -> np.ndarray:
    """A rope whose right part makes a loop over the left part (one crossing, end on top)."""
    n = _straight()
    k = np.arange(len(n))
    t = np.clip((k - 25) / 30.0, 0.0, 1.0) * 2 * np.pi
    out = n.copy()
    out[:, 0] = np.where(k < 25, n[:, 0], n[25, 0] + 0.1 * np.sin(t) + (k - 55).clip(0) * 0.02)
    out[:, 1] = np.where(k < 25, 0.0, 0.1 * (1 - np.cos(t)) - (k - 55).clip(0) * 0.01)
    out[:, 2] = ROPE.radius + np.where((k > 45) & (k < 62), 0.01, 0.0)
    return out


def test_registered_and_interface() -> None:
    script = get_script("figure_eight")
    assert isinstance(script, FigureEightScript)
    assert script.n_steps == 4 and len(script.step_names) == 4
    assert script.goal == "figure_eight" and script.rope == FIGURE_EIGHT_ROPE
    assert script.default_params() == NOMINAL


def test_sample_params_seeded_and_varied() -> None:
    script = FigureEightScript()
    a = script.sample_params(np.random.default_rng(3))
    b = script.sample_params(np.random.default_rng(3))
    c = script.sample_params(np.random.default_rng(4))
    assert a == b and a != c
    assert isinstance(a, FigureEightParams)
    for p in (script.sample_params(np.random.default_rng(s)) for s in range(20)):
        assert abs(p.apex_fraction - NOMINAL.apex_fraction) <= 0.02
        assert 0.06 <= p.tent <= 0.08 and 0.10 <= p.pull <= 0.14
        assert len(p.swing_via) == len(NOMINAL.swing_via)


@pytest.mark.parametrize("step", [0, 1, 2, 3])
def test_plans_are_deterministic_and_valid(step: int) -> None:
    script = FigureEightScript()
    nodes = _straight() if step in (0, 1, 3) else _looped()
    params = script.sample_params(np.random.default_rng(step))
    t1 = script.plan_checked(step, nodes, params)
    t2 = script.plan_checked(step, nodes.copy(), params)
    for g in ("l", "r"):
        a, b = t1.gripper(g), t2.gripper(g)
        np.testing.assert_array_equal(a.hmat_t44, b.hmat_t44)
        np.testing.assert_array_equal(a.opening_t, b.opening_t)
        assert a.hmat_t44.shape == (len(t1), 4, 4)
        assert np.all(a.opening_t >= GRIPPER_CLOSED - 1e-12) and np.all(a.opening_t <= GRIPPER_OPEN + 1e-12)
        assert np.all(a.positions_t3[:, 2] >= ROPE.radius)  # never below the rope's centre line
        rot = a.hmat_t44[:, :3, :3]
        np.testing.assert_allclose(rot[:, :, 2], np.tile([0.0, 0.0, -1.0], (len(t1), 1)), atol=1e-9)  # top-down
        assert not a.closed_t[0] and not a.closed_t[-1]  # starts and ends open (parked)
    assert t1.l.closed_t.any() and (step == 0 or t1.r.closed_t.any() or step == 1)


def test_thread_needs_a_loop() -> None:
    assert not find_crossings(_straight())
    with pytest.raises(StepError):
        thread(_straight())
    assert find_crossings(_looped())
    thread(_looped())


def test_plan_rejects_bad_input() -> None:
    script = FigureEightScript()
    with pytest.raises(ValueError):
        script.plan_checked(4, _straight(), NOMINAL)
    with pytest.raises(ValueError):
        script.plan_checked(0, _straight()[:, :2], NOMINAL)


def test_first_step_executes_without_misgrasp_or_slip() -> None:
    from core.sim.world import RopeWorld

    script = FigureEightScript()
    with RopeWorld(ROPE) as world:
        result = world.execute(script.plan(0, world.nodes(), NOMINAL), record_every=50)
    assert not result.misgrasp and not result.slips
    assert not result.diagnostics.exploded and not result.diagnostics.left_table
