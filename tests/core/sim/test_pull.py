"""The pull test in the real simulator: closure artefacts are rejected, tied knots accepted.

Index letters: n = rope node, k = sample along a construction curve.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams
from core.benchmark.tasks import TASKS
from core.datasets import data_path
from core.demos.library import read_library
from core.knots import analyze, find_crossings
from core.sim.params import DEFAULT_GRIPPER, OVERHAND_ROPE
from core.sim.passthrough import PassThroughMonitor
from core.sim.pull import DEFAULT_PULL, PullParams, PullVerdict, plan_pull, pull_test
from core.sim.state import RopeState
from core.sim.world import RopeWorld
from core.teacher.base import execute

R = OVERHAND_ROPE.radius
LINK = OVERHAND_ROPE.link_length


def _densify(keys_k2: list[tuple[float, float]], step: float = 0.005) -> np.ndarray:
    out = [np.asarray(keys_k2[0], float)]
    for a, b in zip(keys_k2[:-1], keys_k2[1:], strict=True):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.extend(a + (b - a) * k / n for k in range(1, n + 1))
    return np.array(out)


def _bumped(xy_k2: np.ndarray, over_k: list[int], *, half_width: float) -> np.ndarray:
    """Nodes on the table (z = r), lifted by 2 r around the samples ``over_k`` (strands on top)."""
    s_k = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy_k2, axis=0), axis=1))])
    z_k = np.full(len(xy_k2), R)
    for k in over_k:
        z_k = np.maximum(z_k, R + 2 * R * np.clip(1 - np.abs(s_k - s_k[k]) / half_width, 0.0, 1.0))
    return np.column_stack([xy_k2, z_k])


def tail_in_loop(*, sx: float, depth: float, sy: float = 0.15, arm: float = 1.3) -> np.ndarray:
    """A loop (the nodal cubic x = (t^2 - 1) sx, y = t (t^2 - 1) sy, crossing itself at t = +-1) with
    the rope's first end lying inside it: from (-depth sx, 0) the tail runs out under the loop's
    left side, round to the upper arm, through the loop (the t = 1 strand over) and away along the
    lower arm. Closed over the top the end threads the loop (overhand); it only lies there."""
    tail = _densify([(-depth * sx, 0.0), (-0.2, 0.0), (-0.2, 0.25), ((arm**2 - 1) * sx, 0.25),
                     ((arm**2 - 1) * sx, arm * (arm**2 - 1) * sy)])
    t_k = np.linspace(arm, -arm, 400)[1:]
    loop = np.stack([(t_k**2 - 1) * sx, t_k * (t_k**2 - 1) * sy], axis=1)
    out = np.array([2 * arm * sx, -(3 * arm**2 - 1) * sy])
    rest = loop[-1] + np.linspace(0.0, 1.2, 200)[1:, None] * (out / np.linalg.norm(out))
    xy = np.concatenate([tail, loop, rest])
    on_loop_side = len(tail) + int(np.argmin(np.abs(t_k)))  # t = 0: the loop's left side, over the tail
    crossing_in = len(tail) + int(np.argmin(np.abs(t_k - 1.0)))  # t = 1 strand over t = -1
    return _bumped(xy, [on_loop_side, crossing_in], half_width=0.03)


def tangle(seed: int, *, length: float = 1.4, a: float = 15.0, b: float = 25.0, wavelength: float = 0.25
           ) -> np.ndarray:
    """A rope curled into loops (curvature a + b sin(2 pi s / wavelength + phase)), each crossing
    over or under at random: no knot was tied, the strands just lie on each other."""
    rng = np.random.default_rng(seed)
    s_k = np.linspace(0.0, length, 700)
    angle_k = np.concatenate([[0.0], np.cumsum((a + b * np.sin(2 * np.pi * s_k[:-1] / wavelength
                                                               + rng.uniform(0, 2 * np.pi))) * np.diff(s_k))])
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(np.stack([np.cos(angle_k[:-1]), np.sin(angle_k[:-1])], 1)
                                                 * np.diff(s_k)[:, None], axis=0)])
    flat = np.column_stack([xy, np.full(len(xy), R)])
    over_k = [c.i if rng.random() < 0.5 else c.j for c in find_crossings(flat)]
    return _bumped(xy, over_k, half_width=0.02)


def _settled(world: RopeWorld, nodes_n3: np.ndarray) -> RopeState:
    world.reset(RopeWorld.from_nodes(OVERHAND_ROPE, nodes_n3).state())
    world.settle()
    return world.state()


def _monitor(state: RopeState) -> PassThroughMonitor:
    return PassThroughMonitor(link_length=LINK, contact_distance=2 * R + DEFAULT_PULL.contact_margin,
                              last_n3=state.nodes())


@pytest.fixture(scope="module")
def world():
    with RopeWorld(OVERHAND_ROPE) as w:
        yield w


@pytest.fixture(scope="module")
def tied(world: RopeWorld) -> RopeState:
    """The final state of shipped overhand demonstration 0, each segment executed from its recorded
    start state (chained states are not required to match bit for bit: that differs across CPUs)."""
    spec = TASKS["overhand"]
    segments = sorted((s for s in read_library(data_path(spec.library_file)) if s.kind == "demo" and s.demo == 0),
                      key=lambda s: s.step)
    mdp = MDPParams(rope=spec.rope, pull=None)
    out = None
    for seg in segments:
        out = execute(world, RopeState.from_array(seg.rope_state_l13, link_length=LINK), seg.trajectory, params=mdp)
        assert out.failure is None, seg.name
    assert out is not None and out.knot == "overhand"
    return out.next_state


@pytest.mark.parametrize(("sx", "depth"), [(0.1, 0.55), (0.08, 0.4), (0.12, 0.7)])
def test_tail_lying_in_a_loop_is_a_loose_overhand_that_the_pull_rejects(world: RopeWorld, sx: float,
                                                                         depth: float) -> None:
    state = _settled(world, tail_in_loop(sx=sx, depth=depth))
    loose = analyze(state.nodes())
    assert loose.knot_type == "overhand" and loose.n_crossings == 2  # what the classifier alone accepts
    assert analyze(state.nodes(), closure="under").knot_type == "unknot"
    monitor = _monitor(state)
    verdict = pull_test(world, state, goal="overhand", on_step=monitor)
    assert not verdict.passed and verdict.knot_over == "unknot", verdict
    assert not verdict.slipped and verdict.pulled_distance == pytest.approx(DEFAULT_PULL.distance)
    assert monitor.flips == [] and verdict.flips == 0


def test_a_tangle_is_a_loose_overhand_that_the_pull_rejects(world: RopeWorld) -> None:
    state = _settled(world, tangle(96))
    loose = analyze(state.nodes())
    assert loose.knot_type == "overhand" and loose.n_crossings >= 10
    monitor = _monitor(state)
    verdict = pull_test(world, state, goal="overhand", on_step=monitor)
    assert not verdict.passed and not verdict.slipped, verdict
    assert (verdict.knot_over, verdict.knot_under) != ("overhand", "overhand")
    assert monitor.flips == [], monitor.flips


def test_a_tied_demonstration_knot_passes_deterministically_without_pass_through(world: RopeWorld,
                                                                                tied: RopeState) -> None:
    monitor = _monitor(tied)
    first = pull_test(world, tied, goal="overhand", on_step=monitor)
    assert first.passed, first
    assert (first.knot_over, first.knot_under) == ("overhand", "overhand")
    assert not first.slipped and first.pulled_distance == pytest.approx(DEFAULT_PULL.distance)
    # no strand passed through another at any physics step, and capsules barely overlapped
    assert monitor.n_steps > 300 and monitor.flips == []
    assert first.flips == 0 and first.max_penetration < 3e-3
    second = pull_test(world, tied, goal="overhand")  # also without the observer
    assert dataclasses.replace(second, wall_seconds=0.0) == dataclasses.replace(first, wall_seconds=0.0)


def test_the_robots_grip_slips_before_the_knot_is_pulled_through_and_the_verdict_says_so(
        world: RopeWorld, tied: RopeState) -> None:
    weak = PullParams(grip_force=DEFAULT_GRIPPER.max_force)
    verdict = pull_test(world, tied, goal="overhand", params=weak)
    assert verdict.slipped and verdict.pulled_distance < weak.distance - 0.01
    assert not verdict.passed and verdict.reason is not None and verdict.reason.startswith("slipped")
    assert verdict.knot_over == "overhand"  # the knot held: what failed is the pull


def test_pull_plan_grasps_only_the_end_regions_and_pulls_along_the_ends_line() -> None:
    nodes = np.column_stack([np.linspace(-0.7, 0.7, 71), np.zeros(71), np.full(71, R)])
    plan = plan_pull(nodes)
    assert plan.grasp_only == ((0, 1, 2, 3), (66, 67, 68, 69))
    assert np.allclose(plan.u_g2, [[-1.0, 0.0], [1.0, 0.0]])
    start, far = plan.trajectory.l.hmat_t44[0, :3, 3], plan.trajectory.l.hmat_t44[plan.pull_t1, :3, 3]
    assert np.allclose(start, nodes[2]) and np.allclose(far - start, [-0.1, 0.0, DEFAULT_PULL.lift])
    assert plan.trajectory.l.closed_t[: plan.pull_t1 + 1].all() and not plan.trajectory.l.closed_t[-1]
    # a U: the ends lie side by side 1.5 cm apart, both pointing in -x; they are pulled apart across
    u_turn = np.concatenate([nodes[::2][:36], (nodes[::2][:35] + [0.0, 0.015, 0.0])[::-1]])
    folded = plan_pull(u_turn)
    assert np.allclose(folded.u_g2, [[0.0, -1.0], [0.0, 1.0]])
    assert np.allclose(plan_pull(u_turn, params=PullParams(direction="outward")).u_g2, [[-1.0, 0.0], [-1.0, 0.0]])


def test_pull_params_and_verdict_records() -> None:
    for bad in ({"end_inset": 0}, {"distance": 0.0}, {"grip_force": -1.0}, {"direction": "up"}):
        with pytest.raises(ValueError):
            PullParams(**bad)  # type: ignore[arg-type]
    ok = PullVerdict("overhand", "overhand", "overhand", 0.2, 0.2, False, 0, 0.002, None, 3)
    assert ok.passed and ok.reason is None
    assert PullVerdict.from_dict(ok.to_dict()) == ok and ok.to_dict()["passed"] is True
    assert not dataclasses.replace(ok, knot_under="unknot").passed
    assert not dataclasses.replace(ok, slipped=True, pulled_distance=0.15).passed
    assert not dataclasses.replace(ok, flips=1).passed
    assert dataclasses.replace(ok, failure="exploded").reason == "exploded"
