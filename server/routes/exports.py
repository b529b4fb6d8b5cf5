"""Dataset downloads: the labels (built from the database) and the demonstration libraries (the files served)."""

from __future__ import annotations

import datetime as dt
import os
import re
import tempfile
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi import Path as PathParam
from fastapi.responses import FileResponse
from sqlalchemy import select, union
from sqlalchemy.orm import Session
from starlette.background import BackgroundTask

from db.export import export_labels
from db.models import Execution, FailureState
from db.reviews import ReviewFilter
from server.deps import SessionDep
from server.errors import error_responses
from server.labeling.task_info import known_tasks

router = APIRouter(prefix="/exports", tags=["exports"])

HDF5_MEDIA_TYPE = "application/x-hdf5"


def _check_task(session: Session, task: str) -> None:
    """422 naming the known tasks unless ``task`` is one (a task of ``core.benchmark.tasks`` or of any
    stored execution or failure state): a misspelt filter would download an empty file."""
    stored = set(session.scalars(union(select(Execution.task), select(FailureState.task))))
    known = sorted(set(known_tasks()) | stored)
    if task not in known:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"unknown task {task!r}; known: {known}")


@router.get(
    "/labels.h5",
    summary="Download the labels as HDF5",
    description="Every committed step as a group `{execution}-{step:02d}` (`cloud_xyz`, `action`, `knot`, "
    "`pred`, `rope_state`, `candidates/`), failure states as `f{k}`; see `db/export.py` for the layout.",
    response_class=FileResponse,
    responses={200: {"content": {HDF5_MEDIA_TYPE: {}}, "description": "The HDF5 file"}, **error_responses(422)},
)
def export_labels_h5(
    session: SessionDep,
    task: Annotated[str | None, Query(max_length=64, description="Only this task (default: all).")] = None,
    complete_only: Annotated[bool, Query(description="Only executions that ended in the knot.")] = False,
    reviewed: Annotated[ReviewFilter, Query(description="all steps; accepted: only steps a second labeller accepted "
                                            "(and none rejected); not_rejected: all but the rejected ones. An "
                                            "execution is cut at its first excluded step.")] = "all",
) -> FileResponse:
    if task is not None:
        _check_task(session, task)
    handle, name = tempfile.mkstemp(prefix="knotlab-labels-", suffix=".h5")
    os.close(handle)
    path = Path(name)
    try:
        export_labels(session, path, task=task, include_incomplete=not complete_only, reviewed=reviewed)
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    safe_task = re.sub(r"[^A-Za-z0-9_.-]", "_", task) + "-" if task else ""
    filename = f"knotlab-labels-{safe_task}{stamp}.h5"
    return FileResponse(
        path, media_type=HDF5_MEDIA_TYPE, filename=filename, background=BackgroundTask(path.unlink, missing_ok=True)
    )


@router.get(
    "/libraries/{task}.h5",
    summary="Download a task's demonstration library as HDF5",
    description="The library file the server labels against (layout: `core/demos/library.py`).",
    response_class=FileResponse,
    responses={200: {"content": {HDF5_MEDIA_TYPE: {}}, "description": "The HDF5 file"}, **error_responses(404)},
)
def export_library_h5(
    request: Request, task: Annotated[str, PathParam(max_length=64, description="Task name, e.g. overhand.")]
) -> FileResponse:
    try:
        loaded = request.app.state.labeling.libraries.get(task)
    except LookupError as error:
        raise HTTPException(status_code=404, detail=str(error)) from None
    return FileResponse(loaded.path, media_type=HDF5_MEDIA_TYPE, filename=f"{loaded.name.replace('@', '-')}.h5")
