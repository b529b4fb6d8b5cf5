"""Application settings: one frozen dataclass, read from ``KNOTLAB_*`` environment variables only
by ``settings_from_env`` (the app factory calls it when it is given no settings).

    KNOTLAB_DATABASE_URL               SQLAlchemy URL                      sqlite:///knotlab.db
    KNOTLAB_HOST / KNOTLAB_PORT        where the server listens            127.0.0.1 / 8000
    KNOTLAB_TOKEN                      API access token (required beyond localhost)
    KNOTLAB_EXTRA_JOB_MODULES          comma-separated modules that register job kinds
    KNOTLAB_JOB_CONCURRENCY            jobs run at the same time           1
    KNOTLAB_JOB_POLL_SECONDS           worker poll interval                0.5
    KNOTLAB_JOB_PROGRESS_SECONDS       min. interval between progress writes 0.5
    KNOTLAB_JOB_CANCEL_GRACE_SECONDS   then a cancelled job's process is killed 10
    KNOTLAB_RETRAIN_EVERY_N_EXECUTIONS retrain + evaluate after every N completed executions (0 = off)
    KNOTLAB_START_WORKER               run the job worker in this app (1/0)  1
    KNOTLAB_LIBRARY_PATHS              task=path,... demonstration libraries  the shipped core/data/{task}_library.h5
    KNOTLAB_SIM_WORKERS                processes simulating candidates     2
    KNOTLAB_EXECUTOR                   where jobs and candidate simulations run: local (spawned
                                       processes), ray, serial (jobs in their own process; candidates
                                       then still in local processes)      local
    KNOTLAB_RAY_ADDRESS                the Ray cluster of KNOTLAB_EXECUTOR=ray (default: a local Ray)
    KNOTLAB_AUTO_SIMULATE              candidates simulated when a step opens (0 = on request only)  10
    KNOTLAB_PREPARE_AHEAD              prepare the next random start and likely next step in idle
                                       worker time (1/0; server.labeling.prepared)  1
    KNOTLAB_REPLAY_MAX_FRAMES          frames kept per candidate replay     60
    KNOTLAB_VISER                      run the viser 3-D viewer (1/0)       1
    KNOTLAB_VISER_PORT                 its port on 127.0.0.1 (0 = any free; viser moves to port+1 if
                                       busy); pages reach it only through the app (/viser/)  8080
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TypeVar

from core.parallel.executor import EXECUTOR_KINDS, ExecutorKind
from db.session import is_memory_sqlite

ENV_PREFIX = "KNOTLAB_"
LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain"})

T = TypeVar("T")


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Settings:
    database_url: str = "sqlite:///knotlab.db"
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = field(default=None, repr=False)
    extra_job_modules: tuple[str, ...] = ()
    job_concurrency: int = 1
    job_poll_seconds: float = 0.5
    job_progress_seconds: float = 0.5
    job_cancel_grace_seconds: float = 10.0
    retrain_every_n_executions: int = 0
    start_worker: bool = True
    # None: the shipped libraries (core/data/{task}_library.h5) of every known task that exist.
    library_paths: tuple[tuple[str, str], ...] | None = None
    sim_workers: int = 2
    executor: ExecutorKind = "local"  # core.parallel.executor
    ray_address: str | None = None
    auto_simulate: int = 10
    prepare_ahead: bool = True  # the next random start and likely next step (server.labeling.prepared)
    replay_max_frames: int = 60
    viser_enabled: bool = True
    viser_port: int = 8080

    def __post_init__(self) -> None:
        if not self.database_url:
            raise ValueError("database_url must not be empty")
        if is_memory_sqlite(self.database_url):
            # Migrations, the API and every job process open their own connections.
            raise ValueError("an in-memory SQLite database cannot be shared by the app and its jobs; use a file")
        if not 0 < self.port < 65536:
            raise ValueError(f"port must be in 1..65535, got {self.port}")
        if self.token is not None and len(self.token) < 8:
            raise ValueError("the access token must have at least 8 characters")
        if self.job_concurrency < 1:
            raise ValueError(f"job_concurrency must be >= 1, got {self.job_concurrency}")
        for name in ("job_poll_seconds", "job_progress_seconds", "job_cancel_grace_seconds"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.sim_workers < 1:
            raise ValueError(f"sim_workers must be >= 1, got {self.sim_workers}")
        if self.executor not in EXECUTOR_KINDS:
            raise ValueError(f"executor must be one of {', '.join(EXECUTOR_KINDS)}, got {self.executor!r}")
        if self.ray_address is not None and self.executor != "ray":
            raise ValueError("a Ray address (KNOTLAB_RAY_ADDRESS) needs the ray executor (KNOTLAB_EXECUTOR=ray)")
        if self.auto_simulate < 0:
            raise ValueError(f"auto_simulate must be >= 0, got {self.auto_simulate}")
        if self.replay_max_frames < 2:
            raise ValueError(f"replay_max_frames must be >= 2, got {self.replay_max_frames}")
        if not 0 <= self.viser_port < 65536:
            raise ValueError(f"viser_port must be in 0..65535, got {self.viser_port}")
        if self.library_paths is not None:
            tasks = [task for task, _ in self.library_paths]
            if len(set(tasks)) != len(tasks):
                raise ValueError(f"library_paths names a task twice: {tasks}")
        if self.retrain_every_n_executions < 0:
            raise ValueError(f"retrain_every_n_executions must be >= 0, got {self.retrain_every_n_executions}")
        if self.requires_token and self.token is None:
            raise ValueError(
                f"host {self.host!r} is reachable from other machines: an access token is required "
                "(KNOTLAB_TOKEN or --token)"
            )

    @property
    def requires_token(self) -> bool:
        """Whether a token is mandatory (binding beyond localhost). A configured token is enforced
        on every address; without one, requests from other machines are refused anyway."""
        return not is_loopback(self.host)


def _parse(environ: Mapping[str, str], name: str, parse: Callable[[str], T], default: T) -> T:
    raw = environ.get(ENV_PREFIX + name)
    if raw is None or raw.strip() == "":
        return default
    try:
        return parse(raw.strip())
    except ValueError as error:
        raise ValueError(f"{ENV_PREFIX}{name}={raw!r}: {error}") from None


def _bool(raw: str) -> bool:
    lowered = raw.lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise ValueError("expected 1/0, true/false, yes/no or on/off")


def _modules(raw: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in raw.split(",") if part.strip())


def _library_paths(raw: str) -> tuple[tuple[str, str], ...]:
    pairs = []
    for part in raw.split(","):
        if not part.strip():
            continue
        task, sep, path = part.partition("=")
        if not sep or not task.strip() or not path.strip():
            raise ValueError(f"expected task=path, got {part!r}")
        pairs.append((task.strip(), path.strip()))
    return tuple(pairs)


def _executor_kind(raw: str) -> ExecutorKind:
    if raw not in EXECUTOR_KINDS:
        raise ValueError(f"expected one of {', '.join(EXECUTOR_KINDS)}")
    return raw  # narrowed to the Literal by the check above


def executor_from_env(environ: Mapping[str, str] | None = None) -> tuple[ExecutorKind, str | None]:
    """(``KNOTLAB_EXECUTOR``, ``KNOTLAB_RAY_ADDRESS``): what job processes read (they get no settings object)."""
    env = os.environ if environ is None else environ
    return _parse(env, "EXECUTOR", _executor_kind, Settings.executor), _parse(env, "RAY_ADDRESS", str, None)


def settings_from_env(environ: Mapping[str, str] | None = None) -> Settings:
    """Settings from ``KNOTLAB_*`` variables of ``environ`` (default ``os.environ``)."""
    env = os.environ if environ is None else environ
    defaults = Settings()
    return Settings(
        database_url=_parse(env, "DATABASE_URL", str, defaults.database_url),
        host=_parse(env, "HOST", str, defaults.host),
        port=_parse(env, "PORT", int, defaults.port),
        token=_parse(env, "TOKEN", str, None),
        extra_job_modules=_parse(env, "EXTRA_JOB_MODULES", _modules, ()),
        job_concurrency=_parse(env, "JOB_CONCURRENCY", int, defaults.job_concurrency),
        job_poll_seconds=_parse(env, "JOB_POLL_SECONDS", float, defaults.job_poll_seconds),
        job_progress_seconds=_parse(env, "JOB_PROGRESS_SECONDS", float, defaults.job_progress_seconds),
        job_cancel_grace_seconds=_parse(env, "JOB_CANCEL_GRACE_SECONDS", float, defaults.job_cancel_grace_seconds),
        retrain_every_n_executions=_parse(env, "RETRAIN_EVERY_N_EXECUTIONS", int, defaults.retrain_every_n_executions),
        start_worker=_parse(env, "START_WORKER", _bool, defaults.start_worker),
        library_paths=_parse(env, "LIBRARY_PATHS", _library_paths, None),
        sim_workers=_parse(env, "SIM_WORKERS", int, defaults.sim_workers),
        executor=executor_from_env(env)[0],
        ray_address=executor_from_env(env)[1],
        auto_simulate=_parse(env, "AUTO_SIMULATE", int, defaults.auto_simulate),
        prepare_ahead=_parse(env, "PREPARE_AHEAD", _bool, defaults.prepare_ahead),
        replay_max_frames=_parse(env, "REPLAY_MAX_FRAMES", int, defaults.replay_max_frames),
        viser_enabled=_parse(env, "VISER", _bool, defaults.viser_enabled),
        viser_port=_parse(env, "VISER_PORT", int, defaults.viser_port),
    )
