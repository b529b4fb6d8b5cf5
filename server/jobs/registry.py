"""The job kinds the worker can run, registered by the modules that implement them.

A job kind is a function ``func(params: dict, progress: ProgressReporter) -> dict`` plus a
pydantic model that validates its parameters. A module that provides kinds registers each with
one call at import time::

    class TrainParams(BaseModel):
        task: Literal["overhand", "figure_eight"]
        C: float = Field(100.0, gt=0)

    def train(params: dict, progress: ProgressReporter) -> dict:
        ...
        progress(0.5, "solving the QP")   # writes to the DB; raises JobCancelled if cancelled
        return {"model_id": model_id}

    register_job_kind("train", train, TrainParams, description="MMQE on the current labels")

and is listed in ``BUILTIN_JOB_MODULES`` (or, for tests and plug-ins, in the setting
``extra_job_modules`` / ``KNOTLAB_EXTRA_JOB_MODULES``). The app imports those modules at start;
each job's process imports them again (jobs run in spawned processes), so ``func`` must be a
module-level function and the module importable without side effects beyond registering.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

if TYPE_CHECKING:
    from server.jobs.progress import ProgressReporter

JobFunc = Callable[[dict[str, Any], "ProgressReporter"], dict[str, Any]]

# Modules shipped with knotlab that register job kinds (train, evaluate, auto_label come here).
BUILTIN_JOB_MODULES: tuple[str, ...] = ("server.jobs.kinds",)

_REGISTRY: dict[str, JobKind] = {}


class UnknownJobKind(KeyError):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        known = ", ".join(sorted(_REGISTRY)) or "none registered"
        return f"unknown job kind {self.name!r} (known: {known})"


@dataclass(frozen=True)
class JobKind:
    name: str
    func: JobFunc
    params_schema: type[BaseModel]
    description: str = ""

    def validate_params(self, params: dict[str, Any]) -> dict[str, Any]:
        """Validated, normalised (defaults filled in) JSON params; raises pydantic ``ValidationError``."""
        return self.params_schema.model_validate(params).model_dump(mode="json")

    def params_json_schema(self) -> dict[str, Any]:
        return self.params_schema.model_json_schema()


def register_job_kind(name: str, func: JobFunc, params_schema: type[BaseModel], *, description: str = "") -> JobKind:
    """Register ``func`` as job kind ``name``. Registering the same function again is a no-op
    (modules may be imported twice); a different function under a taken name is an error."""
    if not name or len(name) > 64 or not name.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"job kind names are 1-64 letters, digits, '_' or '-', got {name!r}")
    if not (isinstance(params_schema, type) and issubclass(params_schema, BaseModel)):
        raise TypeError(f"params_schema must be a pydantic BaseModel subclass, got {params_schema!r}")
    if getattr(func, "__qualname__", "").count("<locals>"):
        raise ValueError(f"job function {func!r} must be defined at module level (it runs in a spawned process)")
    description = description or (func.__doc__ or "").strip()
    kind = JobKind(name=name, func=func, params_schema=params_schema, description=description)
    existing = _REGISTRY.get(name)
    if existing is not None:
        same = (existing.func.__module__, existing.func.__qualname__) == (func.__module__, func.__qualname__)
        if not same:
            raise ValueError(
                f"job kind {name!r} is already registered by {existing.func.__module__}.{existing.func.__qualname__}"
            )
    _REGISTRY[name] = kind
    return kind


def get_job_kind(name: str) -> JobKind:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownJobKind(name) from None


def registered_job_kinds() -> list[JobKind]:
    return [_REGISTRY[name] for name in sorted(_REGISTRY)]


def job_modules(extra: Iterable[str] = ()) -> tuple[str, ...]:
    """The built-in job modules followed by ``extra`` ones, without duplicates."""
    return tuple(dict.fromkeys([*BUILTIN_JOB_MODULES, *extra]))


def import_job_modules(modules: Iterable[str]) -> None:
    """Import each module so that it registers its kinds; a missing module is a clear error."""
    for module in modules:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as error:
            raise ImportError(f"job module {module!r} cannot be imported: {error}") from error


__all__ = [
    "BUILTIN_JOB_MODULES",
    "JobFunc",
    "JobKind",
    "UnknownJobKind",
    "get_job_kind",
    "import_job_modules",
    "job_modules",
    "register_job_kind",
    "registered_job_kinds",
]
