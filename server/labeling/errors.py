"""Why a labeling request cannot be done; the message says it to the person asking.

The labeling modules raise these and know nothing of HTTP: ``server.errors`` answers them as
404 (``NotFound``), 409 (``Conflict``) and 422 (``InvalidInput``) with the message as ``detail``.
Raised before anything is written, or after a rollback: the database stays unchanged.
"""

from __future__ import annotations


class LabelingError(Exception):
    """A labeling request that cannot be done (use a subclass)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotFound(LabelingError):
    """What the request names does not exist (an execution, a step, a candidate, a segment)."""


class Conflict(LabelingError):
    """The request does not fit the execution's current state (decided, stale, changed meanwhile)."""


class InvalidInput(LabelingError):
    """The request's parameters cannot be acted on (an unknown task, an unsimulated candidate, ...)."""


__all__ = ["Conflict", "InvalidInput", "LabelingError", "NotFound"]
