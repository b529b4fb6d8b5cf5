"""Liveness for scripts and the dashboard; needs no token and reveals no data."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

from server.deps import SessionDep, SettingsDep, WorkerDep
from server.schemas.health import HealthPublic
from server.version import VERSION

router = APIRouter(prefix="/health", tags=["health"])


@router.get("", summary="Is the server up?", response_model=HealthPublic)
def health(session: SessionDep, settings: SettingsDep, worker: WorkerDep) -> HealthPublic:
    revision = session.execute(text("SELECT version_num FROM alembic_version")).scalar()
    return HealthPublic(
        status="ok",
        version=VERSION,
        database_revision=revision,
        worker="disabled" if worker is None else ("running" if worker.is_alive else "stopped"),
        token_required=settings.token is not None,
    )
