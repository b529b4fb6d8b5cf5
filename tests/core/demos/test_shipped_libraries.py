"""Shipped demonstration libraries: load, replay, regenerate, identity transfer."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams, Transition
from core.benchmark.tasks import TASKS
from core.datasets import data_path
from core.demos.library import parse_segment_name, read_library
from core.sim.state import RopeState
from core.sim.world import RopeWorld
from core.teacher import get_script
from core.teacher.base import execute
from core.teacher.library import LIBRARY_SPECS, run_demo_attempt

SHIPPED = ["overhand", "figure_eight"]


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


def _replay(task, segs, world):
    """Execute a demonstration's segments from its recorded start state; the chained start states
    must be exactly the recorded ones. Returns the final outcome."""
    mdp = MDPParams(rope=TASKS[task].rope)
    link = TASKS[task].rope.link_length
    state = RopeState.from_array(segs[0].rope_state_l13, link_length=link)
    out = None
    for s in segs:
        assert state.equals(RopeState.from_array(s.rope_state_l13, link_length=link)), s.name
        out = execute(world, state, s.trajectory, params=mdp)
        assert out.failure is None, (s.name, out.failure)
        state = out.next_state
    return out


@pytest.mark.parametrize("task", SHIPPED)
def test_replaying_sample_of_demonstrations_ties_the_knot(task):
    lib = _library(task)
    demos = _demos(lib)
    keys = sorted(demos)
    rng = np.random.default_rng(0)
    sample = [keys[i] for i in rng.choice(len(keys), size=min(2, len(keys)), replace=False)]
    with RopeWorld(TASKS[task].rope) as world:
        for key in sample:
            assert _replay(task, demos[key], world).knot == TASKS[task].goal, key


def _every_demonstration():
    """(task, kind, k) of every demonstration and recovery of every shipped library."""
    return [(task, kind, k) for task in SHIPPED for (kind, k) in sorted(_demos(_library(task)))]


@pytest.mark.slow
@pytest.mark.parametrize(("task", "kind", "k"), _every_demonstration(), ids=lambda v: str(v))
def test_replaying_whole_library_ties_the_knot(task, kind, k):
    segs = _demos(_library(task))[(kind, k)]
    with RopeWorld(TASKS[task].rope) as world:
        assert _replay(task, segs, world).knot == TASKS[task].goal


@pytest.mark.parametrize("task", SHIPPED)
def test_regenerating_first_demonstration_reproduces_it(task):
    lib = _library(task)
    segs = _demos(lib)[("demo", 0)]
    spec = LIBRARY_SPECS[task]
    run, _ = run_demo_attempt(task, segs[0].seed, starts=spec.starts)
    assert run.success and len(run.records) == len(segs)
    for rec, seg in zip(run.records, segs, strict=True):
        assert np.array_equal(rec.start_state.to_array(), seg.rope_state_l13)
        for g in ("l", "r"):
            a, b = rec.trajectory.gripper(g), seg.trajectory.gripper(g)
            assert np.array_equal(a.hmat_t44, b.hmat_t44) and np.array_equal(a.opening_t, b.opening_t)
        assert np.allclose(rec.cloud_n3.astype(np.float32), seg.cloud_n3)


@pytest.mark.parametrize("task", SHIPPED)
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
