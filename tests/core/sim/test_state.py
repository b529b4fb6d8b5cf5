"""RopeState: array round trip, nodes, building from polylines (pure numpy)."""

import numpy as np
import pytest

from core.sim.params import OVERHAND_ROPE
from core.sim.state import RopeState, state_from_nodes, straight_nodes


def _curve() -> np.ndarray:
    s = np.linspace(0, 1.6, 300)
    return np.stack([s - 0.7, 0.15 * np.sin(4 * s), np.full_like(s, 0.005)], axis=1)


def test_array_round_trip_is_exact() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    st = RopeState(rng.normal(size=(5, 3)), q / np.linalg.norm(q, axis=1, keepdims=True),
                   rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), 0.02)
    back = RopeState.from_array(st.to_array(), link_length=0.02)
    assert back == st and st.to_array().shape == (5, 13)
    arr = st.to_array()
    arr[0, 0] = np.nextafter(arr[0, 0], np.inf)
    assert RopeState.from_array(arr, link_length=0.02) != st  # one ulp makes a different state


def test_state_arrays_are_read_only_and_validated() -> None:
    st = state_from_nodes(_curve(), n_links=70, link_length=0.02, radius=0.005)
    with pytest.raises(ValueError):
        st.position_l3[0, 0] = 1.0
    with pytest.raises(ValueError, match="quaternion_l4"):
        RopeState(np.zeros((3, 3)), np.zeros((2, 4)), np.zeros((3, 3)), np.zeros((3, 3)), 0.02)
    with pytest.raises(ValueError, match="NaN"):
        RopeState(np.full((1, 3), np.nan), [[0, 0, 0, 1.0]], np.zeros((1, 3)), np.zeros((1, 3)), 0.02)


def test_state_from_nodes_follows_the_polyline_with_exact_links() -> None:
    st = state_from_nodes(_curve(), n_links=70, link_length=0.02, radius=0.005)
    nodes = st.nodes()
    assert nodes.shape == (71, 3)
    assert np.allclose(np.linalg.norm(np.diff(nodes, axis=0), axis=1), 0.02, atol=1e-12)
    assert st.max_joint_gap() < 1e-12
    # every node lies on the curve (within the chord sagitta)
    assert np.allclose(nodes[:, 1], 0.15 * np.sin(4 * (nodes[:, 0] + 0.7)), atol=2e-4)
    assert np.all(st.linear_velocity_l3 == 0) and np.all(st.angular_velocity_l3 == 0)


def test_state_from_nodes_lifts_nodes_onto_the_table() -> None:
    line = np.array([[-0.5, 0.0, -0.1], [0.9, 0.0, -0.1]])
    st = state_from_nodes(line, n_links=70, link_length=0.02, radius=0.005, table_top=0.0)
    assert np.allclose(st.nodes()[:, 2], 0.005)


def test_straight_nodes_are_centred() -> None:
    r = OVERHAND_ROPE
    n = straight_nodes(n_links=r.n_links, link_length=r.link_length, radius=r.radius, angle=np.pi / 2)
    assert np.allclose(n.mean(axis=0), [0, 0, r.radius]) and np.allclose(n[-1] - n[0], [0, r.length, 0])


@pytest.mark.parametrize("task", ["overhand", "figure_eight"])
def test_rebuilding_shipped_states_keeps_every_node_in_place(task: str) -> None:
    """A zero-noise rebuild of a simulated rope keeps it where it was (<= 0.1 mm per node, all 200 shipped
    states): the nodes are a rope already and are not resampled (resampling drifted up to 57 mm)."""
    from core.benchmark.tasks import TASKS, load_states

    rope = TASKS[task].rope
    worst = 0.0
    for split in ("eval", "holdout"):
        for state in load_states(task, split).states:
            nodes = state.nodes()
            again = state_from_nodes(nodes, n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius)
            worst = max(worst, float(np.linalg.norm(again.nodes() - nodes, axis=1).max()))
    assert worst <= 1e-4


def test_state_from_nodes_resamples_a_polyline_that_is_not_a_rope() -> None:
    """Nodes half a link apart (twice as many) are resampled into exact links along the same line."""
    rope = OVERHAND_ROPE
    fine = straight_nodes(n_links=2 * rope.n_links, link_length=rope.link_length / 2, radius=rope.radius)
    fine[:, 1] += 0.05 * np.sin(np.linspace(0.0, np.pi, len(fine)))
    state = state_from_nodes(fine, n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius)
    chord = np.linalg.norm(np.diff(state.nodes(), axis=0), axis=1)
    np.testing.assert_allclose(chord, rope.link_length, rtol=1e-6)
    assert np.linalg.norm(state.nodes()[0] - fine[0]) < 1e-9
