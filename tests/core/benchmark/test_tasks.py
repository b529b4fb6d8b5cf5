"""Benchmark protocol: perturbation, task specs, state sets."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.tasks import (
    EVAL_SEED,
    HOLDOUT_SEED,
    PROTOCOL,
    TASKS,
    PerturbParams,
    draw_seeds,
    load_states,
    perturb,
    push,
    restore_length,
    straight_state,
    tent_weights,
)
from core.knots import crossing_count
from core.sim.params import OVERHAND_ROPE
from core.sim.state import RopeState
from core.sim.world import RopeWorld

ROPE = OVERHAND_ROPE


@pytest.fixture(scope="module")
def world():
    with RopeWorld(ROPE) as w:
        yield w


def test_task_specs():
    assert TASKS["overhand"].max_actions == 5 and TASKS["figure_eight"].max_actions == 6
    assert TASKS["overhand"].goal == "overhand" and TASKS["figure_eight"].goal == "figure_eight"
    assert TASKS["figure_eight"].rope.radius > TASKS["overhand"].rope.radius


def test_a_task_grips_as_its_library_was_recorded_and_data_can_be_staged(tmp_path, monkeypatch):
    """Both shipped libraries are of the shared grip. A library staged in ``KNOTLAB_DATA_DIR`` takes the
    shipped one's place and brings its grip to every execution of the task; other files stay shipped."""
    import shutil
    from pathlib import Path

    from core.benchmark.evaluate import EpisodeConfig
    from core.datasets import DATA_DIR, data_path
    from core.sim.params import DEFAULT_GRIPPER, FIGURE_EIGHT_GRIPPER

    assert TASKS["overhand"].gripper == TASKS["figure_eight"].gripper == DEFAULT_GRIPPER
    candidate = Path(__file__).resolve().parents[3] / "docs/results/figure_eight/per_link_grip/figure_eight_library.h5"
    shutil.copy(candidate, tmp_path / "figure_eight_library.h5")
    monkeypatch.setenv("KNOTLAB_DATA_DIR", str(tmp_path))
    assert data_path("figure_eight_library.h5") == tmp_path / "figure_eight_library.h5"
    assert data_path("figure_eight_states.h5") == DATA_DIR / "figure_eight_states.h5"
    assert TASKS["figure_eight"].gripper == FIGURE_EIGHT_GRIPPER
    assert EpisodeConfig.for_task("figure_eight").mdp.gripper == FIGURE_EIGHT_GRIPPER
    assert TASKS["overhand"].gripper == DEFAULT_GRIPPER
    with pytest.raises(FileNotFoundError, match="no shipped data file"):
        data_path("absent.h5")


def test_tents_five_points_fall_to_zero_halfway():
    nodes = straight_state(ROPE).nodes()
    idx, w = tent_weights(nodes, 5)
    assert len(idx) == 5 and np.all(np.diff(idx) > 0)
    spacing = np.diff(idx)
    assert np.all(np.abs(spacing - spacing[0]) <= 1)  # evenly spaced
    assert np.allclose(w[np.arange(5), idx], 1.0, atol=0.1)
    for p in range(4):
        mid = (idx[p] + idx[p + 1]) // 2
        assert w[p, mid] <= 0.1 and w[p, idx[p + 1]] == 0.0
    assert w.sum(axis=0).max() <= 1.0 + 1e-9  # pushes add up without exceeding one push


def test_push_displacement_at_most_10cm():
    nodes = straight_state(ROPE).nodes()
    for seed in range(20):
        d = np.linalg.norm(push(nodes, np.random.default_rng(seed)) - nodes, axis=1)
        assert d.max() <= PROTOCOL.distance + 1e-12
        assert d.max() > 0.09  # a push point moves by the full distance
        assert np.allclose((push(nodes, np.random.default_rng(seed)) - nodes)[:, 2], 0.0)


def test_restore_length_keeps_length():
    nodes = straight_state(ROPE).nodes()
    pushed = push(nodes, np.random.default_rng(3))
    out = restore_length(pushed, n_links=ROPE.n_links, link_length=ROPE.link_length)
    assert abs(np.linalg.norm(np.diff(out, axis=0), axis=1).sum() - ROPE.length) < 1e-9


def test_perturb_follows_protocol_and_is_reproducible(world):
    base = straight_state(ROPE)
    for seed in range(3):
        s = perturb(base, np.random.default_rng(seed), world)
        nodes = s.nodes()
        length = np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum()
        assert abs(length - ROPE.length) < 0.01
        assert crossing_count(nodes) == 0
        world.reset(s)
        assert world.on_table()
        assert nodes[:, 2].max() < 3 * ROPE.radius  # settled on the table
        assert np.abs(np.asarray(s.linear_velocity_l3)).max() < 0.05
        moved = np.linalg.norm(nodes[:, :2] - base.nodes()[:, :2], axis=1)
        assert moved.max() > 0.03  # it was perturbed
        assert perturb(base, np.random.default_rng(seed), world).equals(s)


def test_perturb_redraws_until_accepted(world):
    base = straight_state(ROPE)
    centre_x = float(base.nodes()[:, 0].mean())
    moved_right = perturb(base, np.random.default_rng(0), world, accept=lambda n: n[:, 0].mean() > centre_x + 0.01)
    assert moved_right.nodes()[:, 0].mean() > centre_x + 0.01
    with pytest.raises(ValueError, match="no valid perturbation"):
        perturb(base, np.random.default_rng(0), world, params=PerturbParams(max_tries=3), accept=lambda n: False)


def test_draw_seeds_prefix_stable():
    assert draw_seeds(5, 3) == draw_seeds(5, 10)[:3]
    assert draw_seeds(5, 3) != draw_seeds(6, 3)


STATE_TOLERANCE = 1e-9  # m, and the same bound on quaternions and velocities


def _max_difference(a: RopeState, b: RopeState) -> float:
    return float(np.max(np.abs(a.to_array() - b.to_array())))


@pytest.mark.parametrize("task", ["overhand", "figure_eight"])
def test_shipped_state_sets_are_reproducible(task, world):
    from core.benchmark.tasks import build_state_set
    from core.datasets import data_path
    from core.demos.library import read_library

    ev, ho = load_states(task, "eval"), load_states(task, "holdout")
    assert len(ev) == 100 and len(ho) == 100
    assert ev.seed == EVAL_SEED and ho.seed == HOLDOUT_SEED
    for s in (*ev.states[:5], *ho.states[:5]):
        assert crossing_count(s.nodes()) == 0
    lib = read_library(data_path(TASKS[task].library_file))
    # The module's world holds the overhand rope; other tasks build their own.
    again = build_state_set(task, EVAL_SEED, 2, library=lib, world=world if task == "overhand" else None)
    assert again.sources == ev.sources[:2]
    # The regeneration is bit-exact on the machine that wrote the sets; another CPU rounds the last bits
    # differently (5.6e-17 to 1.4e-16 m measured) and the settle damps them. A changed protocol, seed or
    # source state moves the rope by millimetres.
    for a, b in zip(again.states, ev.states[:2], strict=True):
        assert _max_difference(a, b) < STATE_TOLERANCE
        moved = RopeState.from_array(b.to_array() + np.r_[1e-6, np.zeros(12)], link_length=b.link_length)
        assert _max_difference(a, moved) > STATE_TOLERANCE  # the check can fail
