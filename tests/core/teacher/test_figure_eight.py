"""The figure-eight scripted teacher: pure, deterministic planning of valid trajectories, the checks
between steps, and runs in the real simulator that tie the knot (nominal start always; two seeded
perturbed starts under ``slow``)."""

from __future__ import annotations

import numpy as np
import pytest

from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN
from core.knots import analyze, find_crossings
from core.knots.layout import layout_crossings
from core.sim.params import FIGURE_EIGHT_ROPE
from core.sim.state import straight_nodes
from core.teacher import ScriptRun, get_script, run_script
from core.teacher.base import StepError
from core.teacher.figure_eight import NOMINAL, FigureEightParams, FigureEightScript, thread, wrap

ROPE = FIGURE_EIGHT_ROPE
LOW, HIGH = ROPE.radius, ROPE.radius + 0.02

# A hand-drawn figure-eight in the layout the recipe builds (metres): the standing part comes from
# the left along y = 0, the loop is to the right of crossing A (0, 0), the tail goes down, left, up
# under the standing part at B (-0.07, 0), right over the loop's near side into the loop and down out
# under its bottom (D). (x, y, z) waypoints after the standing part's start.
_LOOP = [(-0.07, 0.0, HIGH), (0.0, 0.0, LOW), (0.06, 0.0, HIGH), (0.12, 0.0, LOW), (0.14, 0.08, LOW),
         (0.08, 0.13, LOW), (0.02, 0.08, LOW), (0.0, 0.0, HIGH), (0.0, -0.07, LOW), (-0.07, -0.07, LOW)]
_AFTER_LOOP = [(-0.3, -0.15, LOW)]
_AFTER_WRAP = [(-0.07, 0.0, LOW), (-0.07, 0.08, LOW), (0.01, 0.07, HIGH), (0.07, 0.06, LOW), (0.06, 0.0, LOW),
               (0.06, -0.12, LOW)]


def _rope(waypoints: list[tuple[float, float, float]]) -> np.ndarray:
    """Nodes (N, 3) one link apart along a polyline that starts straight from the left and then follows
    ``waypoints``; the start is placed so the rope has its full length."""
    w = np.array(waypoints, float)
    rest = float(np.linalg.norm(np.diff(w[:, :2], axis=0), axis=1).sum())
    start = w[0] - [ROPE.length - rest, 0.0, 0.0]
    start[2] = LOW
    pts = np.vstack([start, w])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], ROPE.n_nodes)
    return np.stack([np.interp(t, s, pts[:, k]) for k in range(3)], axis=1)


def _straight() -> np.ndarray:
    return straight_nodes(n_links=ROPE.n_links, link_length=ROPE.link_length, radius=ROPE.radius)


def _looped() -> np.ndarray:
    return _rope(_LOOP + _AFTER_LOOP)


def _wrapped() -> np.ndarray:
    return _rope(_LOOP + _AFTER_WRAP)


def _cut_after_wrap() -> np.ndarray:
    return _rope(_LOOP + _AFTER_WRAP[:2] + [(-0.2, 0.2, LOW)])


def _cut_after_wrap_with_curl() -> np.ndarray:
    """As ``_cut_after_wrap`` with a curl of about 6 links in the end, as a laid end often has."""
    curl = [(-0.2, 0.2, LOW), (-0.24, 0.2, LOW), (-0.24, 0.24, LOW), (-0.22, 0.24, HIGH), (-0.22, 0.16, HIGH)]
    return _rope(_LOOP + _AFTER_WRAP[:2] + curl)


def test_registered_and_interface() -> None:
    script = get_script("figure_eight")
    assert isinstance(script, FigureEightScript)
    assert script.n_steps == 4 and len(script.step_names) == 4
    assert script.goal == "figure_eight" and script.rope == FIGURE_EIGHT_ROPE
    assert script.default_params() == NOMINAL


def test_synthetic_states_and_checks() -> None:
    """The hand-drawn intermediate states are what the checks expect after each step."""
    script = FigureEightScript()
    assert len(find_crossings(_looped())) == 1 and script.check(0, _looped())
    assert len(find_crossings(_wrapped())) == 4 and analyze(_wrapped()).knot_type == "figure_eight"
    assert script.check(2, _wrapped()) and script.check(3, _wrapped())
    assert not script.check(0, _straight()) and not script.check(1, _looped()) and not script.check(3, _looped())
    # the state after the wrap: the figure-eight cut before the thread (crossings A and B only)
    cut = _cut_after_wrap()
    assert len(find_crossings(cut)) == 2 and script.check(1, cut) and analyze(cut).knot_type == "unknot"
    # a curl in the end is not a crossing the steps read: the wrap is done, and the thread is planned
    # from A as without it
    curled = _cut_after_wrap_with_curl()
    assert len(find_crossings(curled)) == 3 and len(layout_crossings(curled)) == 2 and script.check(1, curled)
    thread(curled)


def test_wrap_drags_the_end_from_the_tail_side() -> None:
    """The standing part climbs into A along y = x with the loop to the right, ahead of the climb; the
    tail leaves A downwards (y < x). The end must be dragged under to the other side (y > x), wherever
    the loop's centre lies (reading the side from it dragged this one backwards)."""
    looped = _rope([(-0.1, -0.1, LOW), (0.0, 0.0, LOW), (0.06, 0.0, HIGH), (0.12, 0.0, LOW), (0.14, 0.08, LOW),
                    (0.08, 0.13, LOW), (0.02, 0.08, LOW), (0.0, 0.0, HIGH), (0.0, -0.07, LOW), (0.05, -0.25, LOW)])
    assert FigureEightScript().check(0, looped)
    r = wrap(looped).r
    released = np.flatnonzero(r.closed_t[:-1] & ~r.closed_t[1:])[-1]  # where the end is let go
    x, y = r.positions_t3[released, :2]
    assert y > x + 0.03


def _first_closed_frame(traj, g: str) -> int:
    return int(np.flatnonzero(traj.gripper(g).closed_t)[0])


@pytest.mark.parametrize("step", ["wrap", "thread"])
def test_drag_steps_close_both_grippers_together(step: str) -> None:
    """A tent raised before the end is held drags the short tail away from where the end was planned to be
    grasped (misgrasps from perturbed copies, docs/design.md): both close in one frame. Generators before
    5 closed the left gripper first, and ``for_generator`` still plans that."""
    plan, nodes = {"wrap": (wrap, _looped()), "thread": (thread, _cut_after_wrap())}[step]
    together = plan(nodes, NOMINAL)
    assert _first_closed_frame(together, "l") == _first_closed_frame(together, "r")
    old = plan(nodes, FigureEightScript().for_generator(NOMINAL, 4))
    assert _first_closed_frame(old, "l") < _first_closed_frame(old, "r")


def test_drag_steps_grasp_a_curled_end_where_it_lies_on_the_table() -> None:
    """The end's last links lie on a curl of the rope itself: the end is grasped ``curled_end_reach`` links
    further in than ``end_inset`` (before generator 5: at ``end_inset``); an end on the table at ``end_inset``."""
    old = FigureEightScript().for_generator(NOMINAL, 3)
    for nodes, params, inset in ((_cut_after_wrap_with_curl(), NOMINAL, NOMINAL.end_inset + NOMINAL.curled_end_reach),
                                 (_cut_after_wrap_with_curl(), old, NOMINAL.end_inset),
                                 (_cut_after_wrap(), NOMINAL, NOMINAL.end_inset)):
        traj = thread(nodes, params)
        grasped_at = traj.r.positions_t3[_first_closed_frame(traj, "r"), :2]
        assert np.linalg.norm(grasped_at - nodes[len(nodes) - 1 - inset, :2]) < 1e-6


def test_sample_params_seeded_and_varied() -> None:
    script = FigureEightScript()
    a = script.sample_params(np.random.default_rng(3))
    b = script.sample_params(np.random.default_rng(3))
    c = script.sample_params(np.random.default_rng(4))
    assert a == b and a != c
    assert isinstance(a, FigureEightParams)
    for p in (script.sample_params(np.random.default_rng(s)) for s in range(20)):
        assert abs(p.apex_fraction - NOMINAL.apex_fraction) <= 0.01
        assert 0.06 <= p.tent <= 0.08 and 0.08 <= p.pull <= 0.12
        assert 3 <= p.wrap_offset <= 5 and 4 <= p.thread_offset <= 5
        assert len(p.swing_via) == len(NOMINAL.swing_via)


@pytest.mark.parametrize("step", [0, 1, 2, 3])
def test_plans_are_deterministic_and_valid(step: int) -> None:
    script = FigureEightScript()
    nodes = {0: _straight(), 1: _looped(), 2: _cut_after_wrap(), 3: _wrapped()}[step]
    params = script.sample_params(np.random.default_rng(step))
    t1 = script.plan_checked(step, nodes, params)
    t2 = script.plan_checked(step, nodes.copy(), params)
    for g in ("l", "r"):
        a, b = t1.gripper(g), t2.gripper(g)
        np.testing.assert_array_equal(a.hmat_t44, b.hmat_t44)
        np.testing.assert_array_equal(a.opening_t, b.opening_t)
        assert a.hmat_t44.shape == (len(t1), 4, 4) and np.all(np.isfinite(a.hmat_t44))
        assert np.all(a.opening_t >= GRIPPER_CLOSED - 1e-12) and np.all(a.opening_t <= GRIPPER_OPEN + 1e-12)
        assert np.all(a.positions_t3[:, 2] >= ROPE.radius)  # never below the rope's centre line
        rot = a.hmat_t44[:, :3, :3]
        np.testing.assert_allclose(rot[:, :, 2], np.tile([0.0, 0.0, -1.0], (len(t1), 1)), atol=1e-9)  # top-down
        assert not a.closed_t[0] and not a.closed_t[-1]  # starts and ends open (parked)
        assert a.closed_t.any()  # every step uses both grippers
    other = script.plan_checked(step, nodes, script.sample_params(np.random.default_rng(step + 10)))
    assert len(other) != len(t1) or not np.allclose(other.r.hmat_t44, t1.r.hmat_t44)


def test_steps_need_their_preconditions() -> None:
    with pytest.raises(StepError):
        wrap(_straight())
    with pytest.raises(StepError):
        thread(_looped())  # not wrapped yet
    wrap(_looped())
    thread(_cut_after_wrap())


def test_plan_rejects_bad_input() -> None:
    script = FigureEightScript()
    with pytest.raises(ValueError):
        script.plan_checked(4, _straight(), NOMINAL)
    with pytest.raises(ValueError):
        script.plan_checked(0, _straight()[:, :2], NOMINAL)


def _assert_tied(run: ScriptRun) -> None:
    assert run.success, run.error
    assert [r.step for r in run.records] == [0, 1, 2, 3]
    assert all(r.outcome.failure is None and r.check_passed for r in run.records)
    assert [len(layout_crossings(r.outcome.next_state.nodes())) for r in run.records[:2]] == [1, 2]
    assert run.final_knot == "figure_eight"
    for prev, nxt in zip(run.records[:-1], run.records[1:], strict=True):
        assert nxt.start_state.equals(prev.outcome.next_state)


# Single teacher runs are not reproducible across CPUs (a run from the exact straight rope tied on one
# EPYC and failed its wrap on another), so what is tested is the rate. With generator 3 (layout
# crossings, the wrap's side from the tail) the library build tied 22 of 29 drawn starts, and 216 of
# 230 copies, moved 0.2 mm per node, of the straight rope and the 22 shipped demonstration starts
# (benchmarks/teacher_robustness.py, docs/results/README.md); generator 2 tied 61 of 100 drawn starts
# (benchmarks/teacher_success.py). At a rate of 0.6, fewer than 3 of 10 happens once in 80 runs; a
# broken teacher ties none.
DRAWN_STARTS = 10
MIN_TIED = 3


@pytest.mark.slow  # ten teacher runs, ~5 min
def test_figure_eight_ties_from_drawn_perturbed_starts_at_its_rate() -> None:
    """Starts and sampled parameters exactly as ``benchmarks/teacher_success.py --seed 0`` draws them."""
    from core.sim.world import RopeWorld
    from core.teacher.starts import start_state

    script = FigureEightScript()
    tied = 0
    with RopeWorld(script.rope) as world:
        for s in range(DRAWN_STARTS):
            rng = np.random.default_rng([0, s])
            start = start_state(script.rope, rng, world)
            assert find_crossings(start.nodes()) == []
            run = run_script(script, script.sample_params(rng), start, world)
            if run.success:
                _assert_tied(run)
                tied += 1
    assert tied >= MIN_TIED, f"the teacher tied {tied} of {DRAWN_STARTS} drawn starts"
