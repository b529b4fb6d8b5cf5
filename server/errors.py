"""Uniform JSON errors. Every error response has a human-readable ``detail``; validation errors
(422) keep FastAPI's per-field list under ``errors`` (a NaN or infinity sent is spelled as a string
there) and summarise it in ``detail``. The labeling modules' errors (``server.labeling.errors``) are
answered here with their HTTP status codes."""

from __future__ import annotations

import logging
import math
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm.exc import StaleDataError

from server.labeling.errors import Conflict, InvalidInput, LabelingError, NotFound

log = logging.getLogger(__name__)


class ErrorMessage(BaseModel):
    detail: str


class ValidationErrorMessage(BaseModel):
    detail: str
    errors: list[dict[str, Any]]


def _location(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join(str(part) for part in loc)


def summarize_validation_errors(errors: list[dict[str, Any]]) -> str:
    parts = [f"{_location(error.get('loc', ()))}: {error.get('msg', 'invalid')}" for error in errors[:10]]
    more = f" (and {len(errors) - 10} more)" if len(errors) > 10 else ""
    return "invalid request: " + "; ".join(parts) + more


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries for the given error status codes."""
    descriptions = {
        400: "Bad request (malformed JSON, missing labeler)",
        401: "Missing or invalid access token",
        403: "Not allowed (unknown labeler, remote client without a token)",
        404: "Unknown id",
        409: "Conflict with the current state",
        422: "Invalid parameters",
    }
    return {
        code: {"model": ValidationErrorMessage if code == 422 else ErrorMessage, "description": descriptions[code]}
        for code in codes
    }


def _finite(value: Any) -> Any:
    """``value`` (jsonable) with NaN and infinities spelled as in the JSON that sent them ("NaN",
    "Infinity", "-Infinity"): strict JSON has no such numbers, and the response must still render."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_finite(item) for item in value]
    return value


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = _finite(jsonable_encoder(exc.errors(), custom_encoder={BaseException: str}))
    for error in errors:
        if error.get("type") == "json_invalid":
            reason = (error.get("ctx") or {}).get("error", "invalid JSON")
            return JSONResponse(
                status_code=status.HTTP_400_BAD_REQUEST,
                content={"detail": f"malformed JSON body: {reason}"},
            )
    return JSONResponse(
        status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        content={"detail": summarize_validation_errors(errors), "errors": errors},
    )


LABELING_STATUS: dict[type[LabelingError], int] = {
    NotFound: status.HTTP_404_NOT_FOUND,
    Conflict: status.HTTP_409_CONFLICT,
    InvalidInput: status.HTTP_422_UNPROCESSABLE_CONTENT,
}


async def _labeling_error(request: Request, exc: LabelingError) -> JSONResponse:
    code = next((code for kind, code in LABELING_STATUS.items() if isinstance(exc, kind)), status.HTTP_400_BAD_REQUEST)
    return JSONResponse(status_code=code, content={"detail": exc.message})


async def _stale_data(request: Request, exc: StaleDataError) -> JSONResponse:
    return JSONResponse(
        status_code=status.HTTP_409_CONFLICT,
        content={"detail": "the record was changed by another request meanwhile; reload and try again"},
    )


async def _operational_error(request: Request, exc: OperationalError) -> JSONResponse:
    if "database is locked" in str(exc.orig):
        return JSONResponse(
            status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
            content={"detail": "the database is busy; try again"},
            headers={"Retry-After": "1"},
        )
    log.exception("database error", exc_info=exc)
    return JSONResponse(status_code=500, content={"detail": "database error"})


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(LabelingError, _labeling_error)  # type: ignore[arg-type]
    app.add_exception_handler(StaleDataError, _stale_data)  # type: ignore[arg-type]
    app.add_exception_handler(OperationalError, _operational_error)  # type: ignore[arg-type]
