"""Request dependencies, as ``Annotated`` aliases: ``SessionDep``, ``SettingsDep``, ``WorkerDep``,
``LabelerDep``, and ``require_access`` (the token check every API router depends on).

Labeler identity: a request that labels or launches work names its labeler with the header
``X-Knotlab-Labeler: <name>`` (or ``?labeler=<name>``); the name must have been registered with
``POST /api/labelers``.

Access (``server.access``): with a token configured (mandatory beyond localhost) every API request
carries ``Authorization: Bearer <token>`` or the session cookie a page got for it from
``POST /api/session``; a token in the query string is not accepted. Without a token the app answers
only clients on this machine, whatever address it was bound to.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Query, Request, status
from fastapi.security import APIKeyCookie, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from db.models import Labeler
from server.access import SESSION_COOKIE, AccessError, Unauthenticated, check_access
from server.jobs.worker import JobWorker
from server.settings import Settings

LABELER_HEADER = "X-Knotlab-Labeler"
LABELER_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"

_bearer = HTTPBearer(auto_error=False, description="The server's access token (see `knotlab serve --token`).")
_session_cookie = APIKeyCookie(name=SESSION_COOKIE, auto_error=False,
                               description="The pages' session (POST /api/session with the Bearer token sets it).")


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def _started_state(request: Request, name: str) -> object:
    try:
        return getattr(request.app.state, name)
    except AttributeError:
        raise RuntimeError("the app has not been started (its lifespan did not run)") from None


def get_session(request: Request) -> Iterator[Session]:
    """One session per request. Routes commit explicitly once their work is complete; anything
    not committed (an exception, an HTTPException) is rolled back when the session closes."""
    factory: sessionmaker[Session] = _started_state(request, "session_factory")  # type: ignore[assignment]
    with factory() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


def get_worker(request: Request) -> JobWorker | None:
    return _started_state(request, "worker")  # type: ignore[return-value]


WorkerDep = Annotated[JobWorker | None, Depends(get_worker)]


def require_access(
    request: Request,
    settings: SettingsDep,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    cookie: Annotated[str | None, Depends(_session_cookie)],
) -> None:
    try:
        check_access(settings, client_host=request.client.host if request.client else None,
                     host_header=request.headers.get("host"),
                     bearer=bearer.credentials if bearer is not None else None, cookie=cookie)
    except Unauthenticated as error:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, error.message,
                            headers={"WWW-Authenticate": "Bearer"}) from None
    except AccessError as error:
        raise HTTPException(status.HTTP_403_FORBIDDEN, error.message) from None


def get_labeler(
    session: SessionDep,
    header_name: Annotated[
        str | None,
        Header(alias=LABELER_HEADER, description="Name of the labeler making this request."),
    ] = None,
    query_name: Annotated[
        str | None,
        Query(alias="labeler", description=f"Name of the labeler (alternative to the {LABELER_HEADER} header)."),
    ] = None,
) -> Labeler:
    name = header_name if header_name is not None else query_name
    if name is None or not name.strip():
        raise HTTPException(
            status.HTTP_400_BAD_REQUEST,
            f"this request must name its labeler: header '{LABELER_HEADER}: <name>' or ?labeler=<name>",
        )
    labeler = session.scalar(select(Labeler).where(Labeler.name == name.strip()))
    if labeler is None:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            f"unknown labeler {name.strip()!r}: register the name first with POST /api/labelers",
        )
    return labeler


LabelerDep = Annotated[Labeler, Depends(get_labeler)]
