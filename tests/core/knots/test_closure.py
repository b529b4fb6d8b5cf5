"""The closing arc under everything (``analyze(nodes, closure="under")``).

Ground truth from the construction: closing under everything is closing over everything seen from
below, i.e. the closure over of the rope mirrored in the table plane (z -> -z), which has the same
Alexander polynomial as its mirror image; a knot whose tails cross nothing is the same knot under
both closures; an end hooked into a loop is knotted only by the closure on the side it was hooked
from.
"""

from __future__ import annotations

import numpy as np
import pytest

from core.knots import CLOSURES, analyze, knot_type
from tests.core.knots.test_classify import SHAPES, Shape, overlay_rope, random_rope, rigid_z, rope_flat_tails

MIRROR_Z = np.array([1.0, 1.0, -1.0])


def test_closure_under_is_closure_over_of_the_rope_seen_from_below() -> None:
    differ = 0
    for seed in range(40):
        rope = random_rope(seed)
        under = analyze(rope, closure="under")
        seen_from_below = analyze(rope * MIRROR_Z)
        assert under.closure == "under" and seen_from_below.closure == "over"
        assert under.alexander == seen_from_below.alexander, seed
        assert under.reduced_crossings == seen_from_below.reduced_crossings, seed
        assert under.n_crossings == analyze(rope).n_crossings  # the rope is the same, only the arc differs
        differ += under.alexander != analyze(rope).alexander
    assert differ > 0  # the two closures really do disagree on some of these ropes


@pytest.mark.parametrize("name", list(SHAPES))
@pytest.mark.parametrize("mirror", [False, True])
def test_knot_with_free_tails_is_the_same_under_both_closures(name: str, mirror: bool) -> None:
    unit, alexander, _ = SHAPES[name]
    for width, height, tail in [(0.3, 0.02, 0.05), (0.06, 0.006, 0.6)]:
        shape = Shape(unit, width=width, height=height, mirror=mirror)
        for seed in range(3):
            rope = rigid_z(rope_flat_tails(shape, 200, tail=tail), seed=seed)
            for closure in CLOSURES:
                result = analyze(rope, closure=closure)
                assert result.knot_type == name and result.alexander == alexander, (closure, seed)


def test_end_hooked_into_a_loop_is_a_knot_only_for_the_closure_it_was_hooked_from() -> None:
    """Over strand A then under it: the end dives under the loop's edge and ends inside it. The arc
    rising from the end threads the loop (overhand); the arc going down from it does not. The
    mirror image (under, then over) is the other way round."""
    from_below = rigid_z(overlay_rope(0.01, -0.01), seed=7)
    from_above = rigid_z(overlay_rope(-0.01, 0.01), seed=7)
    assert (knot_type(from_below), knot_type(from_below, closure="under")) == ("overhand", "unknot")
    assert (knot_type(from_above), knot_type(from_above, closure="under")) == ("unknot", "overhand")


def test_unknown_closure_is_rejected() -> None:
    with pytest.raises(ValueError, match="closure"):
        analyze(random_rope(0), closure="sideways")  # type: ignore[arg-type]
