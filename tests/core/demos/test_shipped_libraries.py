"""Shipped demonstration libraries: load, replay, regenerate, identity transfer."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams, Transition
from core.benchmark.tasks import TASKS
from core.datasets import data_path
from core.demos.library import parse_segment_name, read_library
from core.demos.trajectory import GRIPPERS, BimanualTrajectory, GripperTrajectory
from core.sim.state import RopeState
from core.sim.world import RopeWorld
from core.teacher import get_script
from core.teacher.base import execute
from core.teacher.library import LIBRARY_SPECS, run_demo_attempt

SHIPPED = ["overhand", "figure_eight"]
# The figure-eight variants of the replay checks below cost ~4 min together: slow (CI runs them), overhand
# keeps them in the default run.
SHIPPED_FIG8_SLOW = ["overhand", pytest.param("figure_eight", marks=pytest.mark.slow)]


def _library(task):
    return read_library(data_path(TASKS[task].library_file))


def _demos(lib):
    """{(kind, k): [segments in step order]}"""
    out: dict[tuple[str, int], list] = {}
    for s in lib:
        out.setdefault((s.kind, s.demo), []).append(s)
    return {k: sorted(v, key=lambda s: s.step) for k, v in out.items()}


@pytest.mark.parametrize("task", SHIPPED)
def test_library_loads_with_consistent_shapes(task):
    lib = _library(task)
    script = get_script(task)
    rope = TASKS[task].rope
    assert lib.task == task and len(lib) > 0
    assert lib.generator["spec"]["task"] == task and lib.generator["version"] >= 1
    counts = lib.counts_by_step()
    assert sum(counts.values()) == len(lib)
    n_demos = lib.generator["spec"]["n_demos"]
    for step in range(script.n_steps):
        assert counts[("demo", step)] == n_demos
    for s in lib:
        kind, k, step = parse_segment_name(s.name)
        assert (kind, k, step) == (s.kind, s.demo, s.step) and s.task == task
        assert s.rope_state_l13.shape == (rope.n_links, 13)
        assert s.rope_nodes_k3.shape == (rope.n_nodes, 3)
        assert 10 <= len(s.cloud_n3) <= 150
        assert s.trajectory.l.hmat_t44.shape == (len(s.trajectory), 4, 4)
        state = RopeState.from_array(s.rope_state_l13, link_length=rope.link_length)
        assert np.allclose(state.nodes(), s.rope_nodes_k3)
    for (kind, _), segs in _demos(lib).items():
        steps = [s.step for s in segs]
        assert steps == list(range(steps[0], script.n_steps))  # a run to the end of the task
        assert kind == "recovery" or steps[0] == 0


def _nudged(state: RopeState) -> RopeState:
    """The state with every number moved by a few ulps: what another CPU's last-bit rounding does."""
    a = state.to_array()
    return RopeState.from_array(np.nextafter(np.nextafter(a, np.inf), np.inf), link_length=state.link_length)


def _replay_chain(task, segs, world, *, nudge: bool = False) -> tuple[list, list[float]]:
    """Execute a demonstration's segments in a chain from its recorded (optionally nudged) start state,
    as the teacher did. Returns the outcomes and, per later segment, the median node distance between
    the chained and the recorded start state."""
    mdp = MDPParams(rope=TASKS[task].rope)
    link = TASKS[task].rope.link_length
    state = RopeState.from_array(segs[0].rope_state_l13, link_length=link)
    state = _nudged(state) if nudge else state
    outcomes, drift = [], []
    for s in segs:
        recorded = RopeState.from_array(s.rope_state_l13, link_length=link)
        if outcomes:
            drift.append(float(np.median(np.linalg.norm(state.nodes() - recorded.nodes(), axis=1))))
        out = execute(world, state, s.trajectory, params=mdp)
        outcomes.append(out)
        state = out.next_state
    return outcomes, drift


def _assert_ties(task, segs, outcomes) -> None:
    """The outcome class of every step: no failure, the teacher's check passes, the goal at the end."""
    script = get_script(task)
    for s, out in zip(segs, outcomes, strict=True):
        assert out.failure is None, (s.name, out.failure)
        assert script.check(s.step, out.next_state.nodes()), (s.name, out.knot, out.n_crossings)
    assert outcomes[-1].knot == TASKS[task].goal, segs[-1].name


# Chained replays drift from the recorded states across CPUs (last-bit differences amplified by
# contact: 5-25 mm by the end of an overhand demonstration, measured on an AVX2 machine against the
# AVX-512 machine that built the library). Within one machine the chain is bit-exact
# (tests/core/sim/test_determinism.py); across machines only outcome classes are compared exactly.
# A demonstration replayed wrongly (another segment, a truncated trajectory) ends far beyond this.
MAX_MEDIAN_DRIFT = 0.03  # m


# The figure-eight library's chains are not all robust to the last bit: the teacher ties from 8 of 10
# copies of demo17's start moved by 0.2 mm (generator 3; docs/results/README.md), and the sample below
# draws demo17. Its segments are replayed one by one below and in the slow whole-library test.
@pytest.mark.parametrize("task", ["overhand"])
def test_replaying_sample_of_demonstrations_ties_the_knot(task):
    """Two demonstrations replayed as recorded and nudged by a few ulps (a foreign CPU simulated here)
    reach the same outcome class at every step."""
    lib = _library(task)
    demos = _demos(lib)
    keys = sorted(demos)
    rng = np.random.default_rng(0)
    sample = [keys[i] for i in rng.choice(len(keys), size=min(2, len(keys)), replace=False)]
    with RopeWorld(TASKS[task].rope) as world:
        for key in sample:
            for nudge in (False, True):
                outcomes, drift = _replay_chain(task, demos[key], world, nudge=nudge)
                _assert_ties(task, demos[key], outcomes)
                assert max(drift) < MAX_MEDIAN_DRIFT, (key, nudge, drift)


@pytest.mark.parametrize("task", SHIPPED_FIG8_SLOW)
def test_segments_of_a_sample_of_demonstrations_do_what_they_recorded(task):
    """Each segment of two demonstrations, executed from its own recorded start state, passes the
    teacher's check for its step, and the last one ties the goal."""
    lib = _library(task)
    demos = _demos(lib)
    keys = sorted(demos)
    sample = [keys[i] for i in np.random.default_rng(1).choice(len(keys), size=min(2, len(keys)), replace=False)]
    for key in sample:
        _assert_segments_tie(task, demos[key])


def _segment_outcomes(task, segs) -> list:
    """Each segment executed from its own recorded start state."""
    mdp = MDPParams(rope=TASKS[task].rope)
    link = TASKS[task].rope.link_length
    with RopeWorld(TASKS[task].rope) as world:
        return [execute(world, RopeState.from_array(s.rope_state_l13, link_length=link), s.trajectory, params=mdp)
                for s in segs]


def _assert_segments_tie(task, segs) -> None:
    _assert_ties(task, segs, _segment_outcomes(task, segs))


def test_replay_checks_fail_on_a_broken_demonstration():
    """The outcome-class checks are not vacuous: a truncated trajectory or a shifted start fails them."""
    task = "overhand"
    lib = _library(task)
    segs = _demos(lib)[("demo", 0)]
    mdp = MDPParams(rope=TASKS[task].rope)
    link = TASKS[task].rope.link_length
    script = get_script(task)
    start = RopeState.from_array(segs[0].rope_state_l13, link_length=link)
    traj = segs[0].trajectory
    half = len(traj) // 2
    truncated = BimanualTrajectory(**{g: GripperTrajectory(traj.gripper(g).hmat_t44[:half],
                                                           traj.gripper(g).opening_t[:half]) for g in GRIPPERS})
    shifted = start.to_array().copy()
    shifted[:, 1] += 0.1  # 10 cm sideways: the demonstration's grasps miss the rope
    with RopeWorld(TASKS[task].rope) as world:
        for bad_state, bad_traj in ((start, truncated), (RopeState.from_array(shifted, link_length=link), traj)):
            out = execute(world, bad_state, bad_traj, params=mdp)
            assert out.failure is not None or not script.check(segs[0].step, out.next_state.nodes())


# Segment outcomes replayed from their recorded starts are a claim about rates across CPUs, not about
# every segment: a marginal segment's outcome class flips under last-bit differences. Measured on an AVX2
# EPYC against the AVX-512 machine that built the libraries: overhand 146/146 segments on both; the
# generator-2 figure-eight 85/88 (one failing segment per step) against 88/88. The generator-3 figure-
# eight passes on the machine that built it; on AVX2 it is not measured yet. The bound sits below what
# both CPUs measured and far above what a wrong replay gives (tested above).
MIN_SEGMENT_PASS_RATE = {"overhand": 0.95, "figure_eight": 0.9}


def _every_step():
    return [(task, step) for task in SHIPPED for step in range(get_script(task).n_steps)]


@pytest.mark.slow
@pytest.mark.parametrize(("task", "step"), _every_step(), ids=lambda v: str(v))
def test_replaying_whole_library_ties_the_knot_at_its_rate(task, step):
    """Every segment of one step of the library, executed from its own recorded start state: the share
    that passes the step's check (and at the last step ties the goal) stays at the rate measured on
    every CPU kind seen so far."""
    script, goal = get_script(task), TASKS[task].goal
    segs = [s for s in _library(task) if s.step == step]
    outcomes = _segment_outcomes(task, segs)
    passed = [out.failure is None and script.check(step, out.next_state.nodes())
              and (step < script.n_steps - 1 or out.knot == goal)
              for out in outcomes]
    failing = [s.name for s, ok in zip(segs, passed, strict=True) if not ok]
    assert np.mean(passed) >= MIN_SEGMENT_PASS_RATE[task], failing


# Regenerating a demonstration from its seed: the start state is a damped settle, equal across CPUs to
# ~1e-16 m, so it is compared to 1e-9 m; its first trajectory is planned from that state (1e-9 m);
# later steps are planned from chained states and compared like the chained replay.
START_TOLERANCE = 1e-9  # m (and quaternion units, m/s, rad/s)


@pytest.mark.parametrize("task", SHIPPED_FIG8_SLOW)
def test_regenerating_first_demonstration_reproduces_it(task):
    lib = _library(task)
    segs = _demos(lib)[("demo", 0)]
    spec = LIBRARY_SPECS[task]
    run, _ = run_demo_attempt(task, segs[0].seed, starts=spec.starts, gripper=lib.gripper,
                              generator=lib.generator["version"])
    assert run.success, run.error
    assert len(run.records) == len(segs)
    first, seg0 = run.records[0], segs[0]
    assert np.max(np.abs(first.start_state.to_array() - seg0.rope_state_l13)) < START_TOLERANCE
    for g in ("l", "r"):
        a, b = first.trajectory.gripper(g), seg0.trajectory.gripper(g)
        assert a.hmat_t44.shape == b.hmat_t44.shape
        assert np.max(np.abs(a.hmat_t44 - b.hmat_t44)) < 1e-6  # float32-stored poses: 1 ulp at 1 m is 6e-8
        assert np.array_equal(a.opening_t, b.opening_t)
    assert np.allclose(first.cloud_n3.astype(np.float32), seg0.cloud_n3, atol=1e-6)
    for rec, seg in zip(run.records[1:], segs[1:], strict=True):
        d = np.linalg.norm(rec.start_state.nodes() - RopeState.from_array(seg.rope_state_l13,
                                                                          link_length=rec.start_state.link_length).nodes(),
                           axis=1)
        assert float(np.median(d)) < MAX_MEDIAN_DRIFT, seg.name
    assert run.final_knot == TASKS[task].goal


@pytest.mark.parametrize("task", SHIPPED_FIG8_SLOW)
def test_transfer_onto_own_start_state_reproduces_outcome(task):
    lib = _library(task)
    seg = _demos(lib)[("demo", 0)][0]
    rope = TASKS[task].rope
    script = get_script(task)
    state = RopeState.from_array(seg.rope_state_l13, link_length=rope.link_length)
    mdp = MDPParams(rope=rope)
    with RopeWorld(rope) as world:
        direct = execute(world, state, seg.trajectory, params=mdp)
    with Transition(mdp) as transition:
        transferred = transition(state, seg)
    assert transferred.failure is None and direct.failure is None
    assert transferred.knot == direct.knot and transferred.n_crossings == direct.n_crossings
    assert script.check(seg.step, transferred.next_state.nodes()) == script.check(seg.step, direct.next_state.nodes())
    # Geometry agrees only roughly: the identity registration is not exact and the rope amplifies it
    # (the long figure-eight rope slips in the grip: a median 4 cm against 1 cm for the overhand).
    d = np.linalg.norm(transferred.next_state.nodes() - direct.next_state.nodes(), axis=1)
    assert float(np.median(d)) < (0.02 if task == "overhand" else 0.06)


@pytest.mark.parametrize("task", SHIPPED)
def test_info_reports_counts(task, capsys):
    import argparse

    from cli.library import _info

    path = data_path(TASKS[task].library_file)
    assert _info(argparse.Namespace(file=path)) == 0
    out = capsys.readouterr().out
    lib = _library(task)
    assert f"{len(lib)} segments" in out
    for (kind, step), n in lib.counts_by_step().items():
        assert f"{kind:8s} step {step}: {n:4d} segments" in out


@pytest.mark.parametrize(("task", "starts"), [(task, "own") for task in SHIPPED] + [("figure_eight", "others")])
def test_shipped_replay_rates_belong_to_the_shipped_library(task, starts):
    """The replay rates (the bias_cost_replay and bias_cost_cross_start features' input) were measured on
    the shipped library."""
    from core.learning.replay_rates import shipped_replay_rates
    from core.provenance import sha256_file

    rates = shipped_replay_rates(task, starts)
    assert rates.starts == starts
    lib = _library(task)
    assert rates.task == task
    assert rates.provenance["library_sha256"] == sha256_file(data_path(TASKS[task].library_file))
    assert list(rates.counts) == list(lib.names)
    assert all(0 <= s <= r <= rates.copies for s, r in rates.counts.values())
    rate_a = rates.rates_for(lib)
    assert 0 < rate_a.mean() < 1  # some segments do their step from perturbed starts, and not all always
