"""The app factory. ``create_app(settings)`` builds a FastAPI app; nothing is created at import.

On start (lifespan) the app migrates the database to the newest schema, marks jobs that were
left running by a previous process as ``interrupted``, and starts the job worker; on shutdown it
stops the worker (its running jobs become ``interrupted``, ready to be rerun).

Run it with ``knotlab serve`` or ``uvicorn --factory server.app:create_app`` (settings from
``KNOTLAB_*`` environment variables, see ``server.settings``).

Resources live on ``app.state`` (``settings``, ``engine``, ``session_factory``, ``worker``) and are
reached through ``server.deps``; ``app.state.labeling`` (``server.labeling.context.LabelingContext``)
holds the libraries, the candidate-simulation pool, the event broker and the viser bridge, which join the
lifespan the same way (start after the worker, stop before it).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI
from fastapi.routing import APIRoute
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from db.migrate import upgrade_to_head
from db.session import create_db_engine, create_session_factory, session_scope
from server.access import install_log_redaction
from server.deps import require_access
from server.errors import error_responses, install_error_handlers
from server.jobs.registry import import_job_modules, job_modules
from server.jobs.service import mark_running_jobs_interrupted
from server.jobs.worker import JobWorker
from server.labeling.actions import recover
from server.labeling.context import LabelingContext
from server.labeling.events import EventBroker
from server.labeling.libraries import LibraryRegistry, default_library_paths
from server.labeling.prepared import Preparer
from server.labeling.simulator import SimulationService, reset_running
from server.labeling.task_info import task_info
from server.routes import (
    agreement,
    evaluations,
    executions,
    exports,
    health,
    jobs,
    labelers,
    models,
    reviews,
    session,
    tasks,
    viewer,
)
from server.routes.pages import mount_pages
from server.settings import Settings, settings_from_env
from server.version import VERSION
from server.viewer import proxy as viewer_proxy

log = logging.getLogger(__name__)

API_PREFIX = "/api"

OPENAPI_TAGS = [
    {"name": "health", "description": "Liveness; no token needed."},
    {"name": "session", "description": "Browser sessions: the access token exchanged for an HttpOnly cookie."},
    {"name": "tasks", "description": "The knot-tying tasks this server knows, and which have a library loaded."},
    {"name": "labelers", "description": "Who labels. Requests that label or start work name their labeler."},
    {"name": "executions", "description": "Labelled executions: attempts to tie a knot, step by step."},
    {"name": "jobs", "description": "Background jobs (train, evaluate, auto_label): progress, cancel, rerun."},
    {"name": "models", "description": "Trained MMQE models."},
    {"name": "evaluations", "description": "Benchmark evaluations of policies."},
    {"name": "reviews", "description": "A second labeller accepts or rejects committed steps; the review queue."},
    {"name": "agreement", "description": "How often labellers of the same start state chose alike."},
    {"name": "exports", "description": "Dataset downloads (HDF5)."},
    {"name": "viewer", "description": "The viser 3-D viewer: URL to embed, client binding, replay playback."},
]


def _operation_id(route: APIRoute) -> str:
    # Stable, readable ids for generated clients: "jobs-create_job".
    return f"{route.tags[0]}-{route.name}" if route.tags else route.name


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    revision = await run_in_threadpool(upgrade_to_head, settings.database_url)
    engine = create_db_engine(settings.database_url)
    session_factory = create_session_factory(engine)
    with session_scope(session_factory) as session:
        interrupted = mark_running_jobs_interrupted(session)
    if interrupted:
        log.warning("marked jobs %s as interrupted (they were running when the server last stopped)", interrupted)
    worker: JobWorker | None = None
    if settings.start_worker:
        worker = JobWorker(
            session_factory=session_factory,
            database_url=settings.database_url,
            modules=app.state.job_modules,
            concurrency=settings.job_concurrency,
            poll_seconds=settings.job_poll_seconds,
            progress_seconds=settings.job_progress_seconds,
            cancel_grace_seconds=settings.job_cancel_grace_seconds,
        )
        worker.start()
    app.state.engine = engine
    app.state.session_factory = session_factory
    app.state.worker = worker
    labeling = await run_in_threadpool(_start_labeling, settings, session_factory)
    app.state.labeling = labeling
    log.info("knotlab %s: database at revision %s, job worker %s", VERSION, revision, "on" if worker else "off")
    try:
        yield
    finally:
        labeling.broker.close()
        if labeling.viewer is not None:
            await run_in_threadpool(labeling.viewer.stop)
        await run_in_threadpool(labeling.simulator.stop)
        if worker is not None:
            await run_in_threadpool(worker.stop)
        engine.dispose()


def _start_labeling(settings: Settings, session_factory: sessionmaker[Session]) -> LabelingContext:
    """Libraries, the candidate-simulation pool, the event broker and the viser viewer."""
    paths = settings.library_paths if settings.library_paths is not None else default_library_paths()
    libraries = LibraryRegistry.load(paths, session_factory)
    n_reset = reset_running(session_factory)
    if n_reset:
        log.warning("%d candidate simulations were running when the server stopped: queued again", n_reset)
    simulator = SimulationService(session_factory, workers=settings.sim_workers,
                                  max_frames=settings.replay_max_frames,
                                  executor="ray" if settings.executor == "ray" else "local",  # never serial
                                  ray_address=settings.ray_address)
    labeling = LabelingContext(settings=settings, session_factory=session_factory, libraries=libraries,
                               simulator=simulator, broker=EventBroker())
    simulator.listener = labeling.candidate_changed
    simulator.start()
    if settings.prepare_ahead:
        labeling.preparer = Preparer(simulator, count=settings.auto_simulate, max_frames=settings.replay_max_frames)
    if libraries.loaded:
        first = next(iter(libraries.loaded.values()))
        simulator.warm_up(task_info(first.task).mdp)
        # Compile/load the registration kernel off the request path.
        threading.Thread(target=lambda: [lib.rank(lib.library[0].cloud_n3) for lib in libraries.loaded.values()],
                         name="registration-warm-up", daemon=True).start()
    if settings.viser_enabled:
        from server.viewer.bridge import ViewerBridge

        labeling.viewer = ViewerBridge.start(settings=settings, session_factory=session_factory,
                                              libraries=libraries)
    n_requeued = recover(labeling)
    if n_requeued:
        log.info("re-queued %d requested candidate simulations", n_requeued)
    return labeling


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app for ``settings`` (default: from the environment, ``settings_from_env()``)."""
    settings = settings if settings is not None else settings_from_env()
    modules = job_modules(settings.extra_job_modules)
    import_job_modules(modules)  # fail at start, not at the first job, if a module is missing
    app = FastAPI(
        title="knotlab",
        summary="Label knot-tying demonstrations, train MMQE on the labels, evaluate policies.",
        version=VERSION,
        openapi_tags=OPENAPI_TAGS,
        generate_unique_id_function=_operation_id,
        lifespan=_lifespan,
    )
    app.state.settings = settings
    app.state.job_modules = modules
    install_log_redaction(settings)  # no token in the server's log, uvicorn's access log included
    install_error_handlers(app)
    app.include_router(health.router, prefix=API_PREFIX)
    for module in (session, tasks, labelers, executions, reviews, agreement, jobs, models, evaluations, exports,
                   viewer):
        app.include_router(
            module.router,
            prefix=API_PREFIX,
            dependencies=[Depends(require_access)],
            responses=error_responses(401, 403),
        )
    mount_pages(app)  # the browser pages and their assets (web/)
    app.include_router(viewer_proxy.router)  # checks access, its capability and the Origin itself
    return app
