"""How robust a teacher recipe is: the whole script run again from copies of its start moved by a
fraction of a millimetre (issue 17's bar: at least 9 of 10 copies at 0.2 mm tie).

Copy c adds Gaussian noise of ``sigma`` metres to every node, drawn from ``np.random.default_rng([*key,
c])``, and rebuilds the rope at rest through ``state_from_nodes``. The library build
(``core.teacher.library``, ``LibrarySpec.robust_copies``) and ``benchmarks/teacher_robustness.py`` use
different keys, so the benchmark judges a library on copies its build never saw.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from core.sim.state import RopeState, state_from_nodes
from core.teacher.base import KnotScript, ScriptRun, run_script

if TYPE_CHECKING:
    from core.sim.world import RopeWorld

ROBUST_SIGMA = 2e-4  # m per node and axis: issue 17's 0.2 mm


def perturbed_copy(script: KnotScript, start: RopeState, rng: np.random.Generator, sigma: float) -> RopeState:
    """``start`` with Gaussian noise of ``sigma`` on every node, at rest."""
    rope = script.rope
    nodes = start.nodes() + rng.normal(0.0, sigma, size=(rope.n_nodes, 3))
    return state_from_nodes(nodes, n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius)


def run_from_copy(script: KnotScript, params: Any, start: RopeState, world: RopeWorld, *, key: Sequence[int],
                  copy: int, sigma: float = ROBUST_SIGMA) -> ScriptRun:
    """The whole script from copy ``copy`` of ``start`` (see the module docstring)."""
    rng = np.random.default_rng([*key, copy])
    return run_script(script, params, perturbed_copy(script, start, rng, sigma), world)


def copies_tied(script: KnotScript, params: Any, start: RopeState, world: RopeWorld, *, copies: int, need: int,
                key: Sequence[int], sigma: float = ROBUST_SIGMA, first: int = 0) -> tuple[int, int]:
    """(copies tied, copies run) of copies 0, 1, ...: stops as soon as ``need`` ties of ``copies`` are out of
    reach (a rejected recipe costs fewer runs). Copies before ``first`` are known to tie (an earlier check)
    and are not run again."""
    tied = first
    for c in range(first, copies):
        tied += run_from_copy(script, params, start, world, key=key, copy=c, sigma=sigma).success
        if tied + copies - 1 - c < need:
            return tied, c + 1
    return tied, copies
