"""What the labeling app needs to know about a task: its goal knot, action limit and rope.

Taken from ``core.benchmark.tasks.TASKS`` when that module provides it; otherwise from the benchmark protocol
(docs/design.md §8) written down here. ``perturbation_available()`` says whether ``core.benchmark.tasks.perturb``
exists (then new executions start from a perturbed library start state).
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass
from types import ModuleType

from core.benchmark.mdp import MDPParams
from core.sim.params import FIGURE_EIGHT_ROPE, OVERHAND_ROPE, RopeParams

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TaskInfo:
    name: str
    goal: str  # a core.knots.KnotType
    max_actions: int
    rope: RopeParams

    @property
    def mdp(self) -> MDPParams:
        return MDPParams(rope=self.rope)


_FALLBACK = {
    "overhand": TaskInfo("overhand", "overhand", 5, OVERHAND_ROPE),
    "figure_eight": TaskInfo("figure_eight", "figure_eight", 6, FIGURE_EIGHT_ROPE),
}


def _core_tasks() -> ModuleType | None:
    try:
        return importlib.import_module("core.benchmark.tasks")
    except ImportError:
        return None


def known_tasks() -> tuple[str, ...]:
    module = _core_tasks()
    specs = getattr(module, "TASKS", None) if module is not None else None
    return tuple(specs) if specs else tuple(_FALLBACK)


def task_info(task: str) -> TaskInfo:
    """The task's goal, action limit and rope; KeyError naming the known tasks if unknown."""
    module = _core_tasks()
    specs = getattr(module, "TASKS", None) if module is not None else None
    if specs:
        if task not in specs:
            raise KeyError(f"unknown task {task!r}; known: {sorted(specs)}")
        spec = specs[task]
        fallback = _FALLBACK.get(task)
        rope = getattr(spec, "rope", None) or (fallback.rope if fallback else OVERHAND_ROPE)
        return TaskInfo(task, str(spec.goal), int(spec.max_actions), rope)
    if task not in _FALLBACK:
        raise KeyError(f"unknown task {task!r}; known: {sorted(_FALLBACK)}")
    return _FALLBACK[task]


def perturbation_available() -> bool:
    module = _core_tasks()
    return module is not None and callable(getattr(module, "perturb", None))
