"""Start states of demonstrations: a straight rope roughly centred on the table and roughly along
world x, perturbed by the benchmark protocol (``core.benchmark.tasks.perturb``).

The rotation stays within ``max_angle`` (registration reliably handles small rotations only) and the
centre within ``max_offset`` of the table's centre. A start state is a pure function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from core.benchmark.tasks import PROTOCOL, PerturbParams, perturb, straight_state
from core.sim.params import RopeParams
from core.sim.state import RopeState

if TYPE_CHECKING:
    from core.sim.world import RopeWorld


@dataclass(frozen=True)
class StartParams:
    max_angle: float = 0.1  # rad
    max_offset: float = 0.03  # m, per axis
    perturbation: PerturbParams = PROTOCOL


DEFAULT_STARTS = StartParams()


def start_state(rope: RopeParams, rng: np.random.Generator, world: RopeWorld, *,
                params: StartParams = DEFAULT_STARTS) -> RopeState:
    """A settled demonstration start state drawn from ``rng``."""
    angle = float(rng.uniform(-params.max_angle, params.max_angle))
    cx, cy = (float(v) for v in rng.uniform(-params.max_offset, params.max_offset, 2))
    base = straight_state(rope, centre_xy=(cx, cy), angle=angle)
    return perturb(base, rng, world, params=params.perturbation)
