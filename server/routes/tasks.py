"""The tasks this server knows (``core.benchmark.tasks.TASKS``) and the library loaded for each: what
the pages offer as task choices."""

from __future__ import annotations

from fastapi import APIRouter, Request

from server.labeling.task_info import known_tasks, task_info
from server.schemas.tasks import TaskList, TaskPublic

router = APIRouter(prefix="/tasks", tags=["tasks"])


@router.get("", summary="The registered tasks, with their loaded libraries", response_model=TaskList)
def list_tasks(request: Request) -> TaskList:
    libraries = getattr(getattr(request.app.state, "labeling", None), "libraries", None)
    loaded = libraries.loaded if libraries is not None else {}
    missing = libraries.missing if libraries is not None else {}
    items = []
    for name in known_tasks():
        info = task_info(name)
        lib = loaded.get(name)
        error = None if lib is not None else missing.get(name, f"no demonstration library is configured for {name!r}")
        items.append(TaskPublic(name=name, goal=info.goal, max_actions=info.max_actions,
                                library=lib.name if lib is not None else None, library_error=error))
    return TaskList(items=items, total=len(items))
