"""The browser pages: ``/`` and ``/dashboard`` (research dashboard), ``/label`` (labeling page;
deep links ``/label?execution=ID&step=N``), ``/review`` (a second labeller's review queue; deep links
``/review?execution=ID&step=N``) and their assets under ``/static`` (``web/``).

The pages are static files: they hold no data and need no token. A token the user opened them with
(``#token=``, or ``?token=``) is traded once for the session cookie (``POST /api/session``,
``server.access``) and dropped from the address bar; without a session they say how to pass the token.
They name their labeler from local storage. No build step: plain HTML, ES modules and CSS.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

WEB_DIR = Path(__file__).resolve().parents[2] / "web"
STATIC_PREFIX = "/static"

router = APIRouter(tags=["pages"], include_in_schema=False)

# The pages change with the code, not per request: let the browser revalidate them every time so an
# expert never labels with a stale page after an update.
_NO_STALE = {"Cache-Control": "no-cache"}


def _page(name: str) -> FileResponse:
    return FileResponse(WEB_DIR / name, media_type="text/html", headers=_NO_STALE)


@router.get("/")
def index() -> FileResponse:
    return _page("dashboard.html")


@router.get("/dashboard")
def dashboard() -> FileResponse:
    return _page("dashboard.html")


@router.get("/label")
def label() -> FileResponse:
    return _page("label.html")


@router.get("/review")
def review() -> FileResponse:
    return _page("review.html")


class _RevalidatedStatic(StaticFiles):
    async def get_response(self, path, scope):
        response = await super().get_response(path, scope)
        response.headers.setdefault("Cache-Control", "no-cache")
        return response


def mount_pages(app: FastAPI) -> None:
    """Add the page routes and the ``/static`` mount to ``app``."""
    app.include_router(router)
    app.mount(STATIC_PREFIX, _RevalidatedStatic(directory=WEB_DIR), name="static")
