"""What the labeling app needs to know about a task: its goal knot, action limit, rope and how its
actions are executed and judged (``core.benchmark.tasks.TASKS``, docs/design.md §8)."""

from __future__ import annotations

from dataclasses import dataclass

from core.benchmark.mdp import MDPParams
from core.benchmark.tasks import TASKS
from core.sim.params import GripperParams, RopeParams
from core.sim.pull import PullParams


@dataclass(frozen=True)
class TaskInfo:
    name: str
    goal: str  # a core.knots.KnotType
    max_actions: int
    rope: RopeParams
    pull: PullParams
    gripper: GripperParams

    @property
    def mdp(self) -> MDPParams:
        """As benchmark episodes execute actions: a candidate ties the knot only if it survives the pull."""
        return MDPParams(rope=self.rope, gripper=self.gripper, goal=self.goal, pull=self.pull)  # type: ignore[arg-type]


def known_tasks() -> tuple[str, ...]:
    return tuple(TASKS)


def task_info(task: str) -> TaskInfo:
    """The task's goal, action limit, rope, pull test and grip; KeyError naming the known tasks if unknown."""
    if task not in TASKS:
        raise KeyError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    spec = TASKS[task]
    return TaskInfo(task, str(spec.goal), int(spec.max_actions), spec.rope, spec.pull, spec.gripper)


def perturbation_available() -> bool:
    """New executions start from a perturbed library start state (``core.benchmark.tasks.perturb``)."""
    return True
