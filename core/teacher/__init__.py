"""Scripted teachers: one knot script per task (``core.teacher.base`` defines the interface).

``get_script("overhand")`` returns the overhand script; scripts are imported lazily so that a task's
script module is loaded only when used. ``core.teacher.library.build_library`` generates a task's
library from a seed, its attempts on a ``core.parallel`` executor (the result does not depend on it).
"""

from __future__ import annotations

import importlib

from core.teacher.base import KnotScript, ScriptRun, StepError, StepRecord, run_script

SCRIPT_MODULES: dict[str, tuple[str, str]] = {
    "overhand": ("core.teacher.overhand", "OverhandScript"),
    "figure_eight": ("core.teacher.figure_eight", "FigureEightScript"),
}
TASK_NAMES = tuple(SCRIPT_MODULES)


def get_script(task: str) -> KnotScript:
    """A new instance of the scripted teacher for ``task``."""
    try:
        module_name, class_name = SCRIPT_MODULES[task]
    except KeyError:
        raise ValueError(f"no scripted teacher for task {task!r}; known: {list(SCRIPT_MODULES)}") from None
    script: KnotScript = getattr(importlib.import_module(module_name), class_name)()
    return script


__all__ = ["SCRIPT_MODULES", "TASK_NAMES", "KnotScript", "ScriptRun", "StepError", "StepRecord", "get_script",
           "run_script"]
