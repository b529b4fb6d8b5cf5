"""The pages' session: exchange the access token (``Authorization: Bearer``) once for an HttpOnly,
SameSite=Strict cookie, so that event streams, downloads and the viser view (which cannot send a
header) need no token in their URLs (``server.access``)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from server.access import SESSION_COOKIE, session_value
from server.deps import SettingsDep
from server.errors import error_responses
from server.schemas.session import SessionPublic

router = APIRouter(prefix="/session", tags=["session"])


@router.post("", summary="Start a browser session (sets the session cookie)", response_model=SessionPublic,
             responses=error_responses(401, 403))
def start_session(request: Request, response: Response, settings: SettingsDep) -> SessionPublic:
    if settings.token is not None:
        response.set_cookie(SESSION_COOKIE, session_value(settings.token), httponly=True, samesite="strict",
                            secure=request.url.scheme == "https", path="/")
    return SessionPublic(token_required=settings.token is not None, cookie=settings.token is not None)


@router.delete("", summary="End the browser session (clears the cookie)", response_model=SessionPublic)
def end_session(response: Response, settings: SettingsDep) -> SessionPublic:
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict")
    return SessionPublic(token_required=settings.token is not None, cookie=False)
