"""Policies of the demonstration MDP behind one interface (paper §VI-A, docs/design.md §7).

Index letters: a = action (library segment), m = feature.

- ``NearestNeighbour``: the segment with the lowest cheap registration cost (Schulman et al.; Eq. 1).
- ``Reactive``: argmax_a Q(s, a) of a learnt ``QModel``.
- ``Lookahead``: beam search with the true simulator. Level 1 simulates the ``width`` root actions
  with the largest Q. Every further level scores the children of all open nodes by
  ``-steps * step_cost + Q(node, a)``, simulates the best ``width`` of them (a beam over the whole
  level, not per node) and keeps the non-terminal results open. A child that ties the goal knot
  (``Outcome.reached``: a knot that survives the pull test) scores +inf and stops the search (act on
  its root action at once); a failed child scores -inf. An open node that is not expanded further is
  a leaf with value ``-steps * step_cost + max_a Q``; an expanded node takes the max of its
  children. The policy acts on the root child with the best backed-up value. The depth is capped by
  the actions left in the episode (a knot found later than that would not count). The simulated
  outcome of the chosen root child is returned with the decision so that the episode runner does not
  simulate it again, and all outcomes are cached by (state, action), so the next decision reuses the
  subtree it already simulated.

All choices are deterministic: ties go to the lowest action index (and, in the beam, to the node
opened first). Costs, features and Q-values are functions of the observed cloud only; simulation
outcomes are functions of (state, action) only (``core.benchmark.mdp``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from core.benchmark.mdp import Outcome, Transition
from core.knots import KnotType
from core.learning.features import FeatureExtractor
from core.learning.qmodel import QModel
from core.sim.state import RopeState


@dataclass(frozen=True)
class DecisionContext:
    """What a policy may know about the episode: the goal knot, the step index and the actions left
    (including the one being chosen)."""

    goal: KnotType
    step: int = 0
    remaining: int = 5


@dataclass(frozen=True, eq=False)
class Decision:
    """The chosen action (index into the library and segment name); ``outcome``: its simulated
    result if the policy already simulated it (lookahead), else None; ``info``: diagnostics."""

    action: int
    name: str
    outcome: Outcome | None = None
    info: dict[str, Any] = field(default_factory=dict)


class Policy(Protocol):
    name: str

    def choose(self, state: RopeState, cloud_n3: np.ndarray, *, context: DecisionContext) -> Decision: ...


def _top(values_a: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k largest values, largest first, ties to the lowest index."""
    return np.argsort(-values_a, kind="stable")[:k]


class NearestNeighbour:
    """Lowest cheap registration cost (ties: lowest index)."""

    name = "nn"

    def __init__(self, extractor: FeatureExtractor) -> None:
        self.extractor = extractor

    def choose(self, state: RopeState, cloud_n3: np.ndarray, *, context: DecisionContext) -> Decision:
        cost_a = self.extractor.costs(cloud_n3)
        a = int(np.argmin(cost_a))
        return Decision(a, self.extractor.library.names[a], info={"cost": float(cost_a[a])})


class Reactive:
    """argmax_a Q(s, a) (ties: lowest index)."""

    name = "reactive"

    def __init__(self, model: QModel, extractor: FeatureExtractor) -> None:
        if model.n_features != extractor.n_features:
            raise ValueError(f"model has {model.n_features} weights, extractor makes {extractor.n_features} features")
        self.model = model
        self.extractor = extractor

    def q_values(self, cloud_n3: np.ndarray) -> np.ndarray:
        return self.model.q_values(self.extractor.state_features(cloud_n3))

    def choose(self, state: RopeState, cloud_n3: np.ndarray, *, context: DecisionContext) -> Decision:
        q_a = self.q_values(cloud_n3)
        a = int(np.argmax(q_a))
        return Decision(a, self.extractor.library.names[a], info={"q": float(q_a[a])})


def state_key(state: RopeState) -> str:
    return hashlib.sha1(np.ascontiguousarray(state.to_array()).tobytes()).hexdigest()


class OutcomeCache:
    """Simulated outcomes by (state, action), LRU; replay frames are dropped to bound memory."""

    def __init__(self, transition: Transition, library_segments: list[Any], *, size: int = 256) -> None:
        self.transition = transition
        self.segments = library_segments
        self.size = size
        self._cache: OrderedDict[tuple[str, int], Outcome] = OrderedDict()
        self.n_simulated = 0
        self.n_hits = 0

    def get(self, state: RopeState, cloud_n3: np.ndarray, a: int) -> Outcome:
        key = (state_key(state), a)
        hit = self._cache.get(key)
        if hit is not None:
            self.n_hits += 1
            self._cache.move_to_end(key)
            return hit
        out = self.transition(state, self.segments[a], scene_cloud_n3=cloud_n3)
        self.n_simulated += 1
        out = dataclasses.replace(out, execution=None)
        self._cache[key] = out
        if len(self._cache) > self.size:
            self._cache.popitem(last=False)
        return out


@dataclass(eq=False)
class _Node:
    root_child: int  # position in the root's candidate list
    state: RopeState
    cloud_n3: np.ndarray
    steps: int
    value: float = -math.inf  # backed-up value
    children: list[_Node] = field(default_factory=list)
    expanded: bool = False
    failed: bool = False


class Lookahead:
    """Beam-search lookahead with ``width`` and ``depth`` (see the module docstring)."""

    name = "lookahead"

    def __init__(self, model: QModel, extractor: FeatureExtractor, transition: Transition, *, width: int = 3,
                 depth: int = 3, cache_size: int = 256) -> None:
        if width < 1 or depth < 1:
            raise ValueError(f"need width >= 1 and depth >= 1, got {width}, {depth}")
        self.reactive = Reactive(model, extractor)
        self.model = model
        self.extractor = extractor
        self.width = width
        self.depth = depth
        self.step_cost = model.params.step_cost
        self.cache = OutcomeCache(transition, extractor.library.segments, size=cache_size)

    def _q(self, cloud_n3: np.ndarray) -> np.ndarray:
        return self.reactive.q_values(cloud_n3)

    def choose(self, state: RopeState, cloud_n3: np.ndarray, *, context: DecisionContext) -> Decision:
        names = self.extractor.library.names
        depth = max(1, min(self.depth, context.remaining))
        q_root = self._q(cloud_n3)
        root_actions = [int(a) for a in _top(q_root, self.width)]
        sims_before = self.cache.n_simulated
        # Level 1: the root's best actions by Q.
        root_nodes: list[_Node | None] = []
        root_outcomes: list[Outcome] = []
        for i, a in enumerate(root_actions):
            out = self.cache.get(state, cloud_n3, a)
            root_outcomes.append(out)
            if out.reached(context.goal):
                return Decision(a, names[a], out, {"value": math.inf, "level": 1,
                                                   "simulated": self.cache.n_simulated - sims_before})
            root_nodes.append(None if out.failure is not None else
                              _Node(i, out.next_state, out.next_cloud_n3, 1))
        frontier = [n for n in root_nodes if n is not None]
        for level in range(2, depth + 1):
            if not frontier:
                break
            scored: list[tuple[float, int, int, _Node]] = []  # (score, node order, action, node)
            for order, node in enumerate(frontier):
                q_a = self._q(node.cloud_n3)
                for a in _top(q_a, self.width):
                    scored.append((-node.steps * self.step_cost + float(q_a[a]), order, int(a), node))
            scored.sort(key=lambda t: (-t[0], t[1], t[2]))
            next_frontier: list[_Node] = []
            for _score, _order, a, node in scored[: self.width]:
                out = self.cache.get(node.state, node.cloud_n3, a)
                node.expanded = True
                if out.reached(context.goal):
                    i = node.root_child
                    ra = root_actions[i]
                    return Decision(ra, names[ra], root_outcomes[i],
                                    {"value": math.inf, "level": level,
                                     "simulated": self.cache.n_simulated - sims_before})
                if out.failure is not None:
                    node.children.append(_Node(node.root_child, out.next_state, out.next_cloud_n3, level,
                                               failed=True))
                    continue
                child = _Node(node.root_child, out.next_state, out.next_cloud_n3, level)
                node.children.append(child)
                next_frontier.append(child)
            frontier = next_frontier
        values = [self._backup(n) if n is not None else -math.inf for n in root_nodes]
        best = int(np.argmax(values)) if any(v > -math.inf for v in values) else 0
        a = root_actions[best]
        return Decision(a, names[a], root_outcomes[best],
                        {"value": values[best], "root_values": values,
                         "simulated": self.cache.n_simulated - sims_before})

    def _backup(self, node: _Node) -> float:
        if node.failed:
            node.value = -math.inf
        elif node.expanded:
            node.value = max(self._backup(c) for c in node.children)
        else:  # a leaf: steps taken plus the learnt cost-to-go
            node.value = -node.steps * self.step_cost + float(np.max(self._q(node.cloud_n3)))
        return node.value


__all__ = ["Decision", "DecisionContext", "Lookahead", "NearestNeighbour", "OutcomeCache", "Policy", "Reactive",
           "state_key"]
