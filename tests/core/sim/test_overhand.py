"""A knot tied in simulation by a scripted gripper sequence is an overhand knot and stays one
when both ends are pulled apart (tests/scripted_overhand.py's fixed recipe)."""

import numpy as np
import pytest

from core.knots import analyze, knot_type
from core.sim.params import OVERHAND_ROPE
from core.sim.state import straight_nodes
from core.sim.world import RopeWorld
from tests import scripted_overhand as scripted

MAX_PENETRATION = 4e-3  # of 10 mm rope diameter, at the worst frame of a tightening


def _tie(world: RopeWorld) -> list:
    """Run the four scripted steps; returns (name, result, knot type after settling) per step."""
    out = []
    for step in scripted.OVERHAND_STEPS:
        res = world.execute(step(world.nodes()), record_every=5)
        world.settle()
        out.append((step.__name__, res, knot_type(world.nodes())))
    return out


def test_scripted_overhand_knot_ties_and_stays_tied_when_pulled() -> None:
    with RopeWorld(OVERHAND_ROPE) as w:
        w.settle()
        steps = _tie(w)
        kinds = [k for _, _, k in steps]
        assert kinds == ["unknot", "unknot", "overhand", "overhand"], kinds
        for name, res, _ in steps:
            d = res.diagnostics
            assert not res.misgrasp and not d.exploded and not d.left_table, (name, d)
            assert d.max_penetration < MAX_PENETRATION, (name, d)
        # tightening pulls until the rope slips out of a gripper (the knot took the full grasp force)
        # and it is an overhand knot at every recorded frame
        _, tight, _ = steps[3]
        assert tight.slips
        assert all(knot_type(n) == "overhand" for n in tight.nodes_fn3)
        after = analyze(w.nodes())
        assert after.knot_type == "overhand" and after.determinant == 3


@pytest.mark.slow
def test_scripted_overhand_is_reliable_from_perturbed_starts() -> None:
    ok = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        nodes = straight_nodes(n_links=70, link_length=0.02, radius=0.005, angle=rng.uniform(-0.3, 0.3),
                               centre_xy=tuple(rng.uniform(-0.05, 0.05, 2)))
        t = np.linspace(0, 1, len(nodes))
        nodes[:, 1] += sum(a * np.sin((k + 1) * np.pi * t) for k, a in enumerate(rng.uniform(-0.03, 0.03, 3)))
        with RopeWorld.from_nodes(OVERHAND_ROPE, nodes) as w:
            w.settle()
            ok += _tie(w)[-1][2] == "overhand"
    assert ok >= 5
