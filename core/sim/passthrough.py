"""Detecting a strand that passes through another between two rope poses a short time apart.

Index letters: n = rope node, s = segment (nodes s, s + 1; capsule s), l = capsule.

Seen from above (projection along z), a strand that passes through another keeps crossing it but
swaps which of the two is over, while the two touch. Real motion cannot do that: to get from over
to under, one strand has to slide off the other sideways or around an end, so the crossing leaves
the projection in between. A *flip* is a crossing of the later pose whose segments (each index
allowed to shift by one: the crossing may slide onto a neighbouring segment) crossed in the earlier
pose, always with the other strand over, and whose segments' axes are closer than
``contact_distance`` in both poses. The same segment pair is the same crossing (two straight
segments cross at most once); a neighbouring pair only if the crossing point moved less than
``match_distance`` on the table (otherwise it is a new crossing: a strand swept over a node of
another, which makes two crossings at once, next to an older one with the other strand over).

Meant for poses one physics step apart (``RopeWorld.execute(on_step=PassThroughMonitor(...))``),
between which nothing moves more than a few millimetres; poses further apart (recorded frames) may
miss a flip that happened and was undone in between.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.knots import find_crossings
from core.sim.geometry import nodes_from_poses, segment_distances

MATCH_DISTANCE = 0.003  # m: a crossing moves far less between physics steps (strands move ~1 mm)


@dataclass(frozen=True)
class Flip:
    """Segments ``i < j`` of the later pose swapped over/under while touching; ``step``: when."""

    i: int
    j: int
    step: int = -1


def crossing_flips(before_n3: np.ndarray, after_n3: np.ndarray, *, contact_distance: float,
                   match_distance: float = MATCH_DISTANCE, step: int = -1) -> list[Flip]:
    """Flips (see the module docstring) from pose ``before_n3`` to ``after_n3`` (N, 3) each."""
    before = np.asarray(before_n3, float)
    after = np.asarray(after_n3, float)
    if before.shape != after.shape or before.ndim != 2 or before.shape[1] != 3:
        raise ValueError(f"poses must be two (N, 3) arrays of one shape, got {before.shape}, {after.shape}")
    earlier = {(c.i, c.j): c for c in find_crossings(before)}
    flips = []
    for c in find_crossings(after):
        same = earlier.get((c.i, c.j))
        if same is not None:
            seen = [same]
        else:  # slid onto a neighbouring segment: near where it was (a new crossing appears elsewhere)
            here = np.asarray(c.position)
            seen = [e for i in (c.i - 1, c.i, c.i + 1) for j in (c.j - 1, c.j, c.j + 1)
                    if (e := earlier.get((i, j))) is not None
                    and float(np.linalg.norm(np.asarray(e.position) - here)) < match_distance]
        if not seen or any(e.i_over == c.i_over for e in seen):
            continue
        ends = [c.i, c.i + 1, c.j, c.j + 1]
        d = segment_distances(*(np.stack([before[ends[k]], after[ends[k]]]) for k in range(4)))
        if float(d.max()) < contact_distance:
            flips.append(Flip(c.i, c.j, step))
    return flips


@dataclass(eq=False)
class PassThroughMonitor:
    """A ``RopeWorld.execute`` step observer collecting flips between consecutive physics steps;
    ``last_n3``: the latest pose seen (set it to the rope before the execution to check step 1 too)."""

    link_length: float
    contact_distance: float
    flips: list[Flip] = field(default_factory=list)
    n_steps: int = 0
    last_n3: np.ndarray | None = None

    def __call__(self, step: int, position_l3: np.ndarray, quaternion_l4: np.ndarray) -> None:
        nodes = nodes_from_poses(position_l3, quaternion_l4, self.link_length)
        if self.last_n3 is not None:
            self.flips.extend(crossing_flips(self.last_n3, nodes, contact_distance=self.contact_distance,
                                             step=step))
        self.last_n3 = nodes
        self.n_steps += 1
