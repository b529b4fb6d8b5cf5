"""Engines and sessions. Nothing is created at import time: callers own their engine.

SQLite connections get WAL journaling (readers do not block the writer), foreign keys ON (SQLite
ignores them otherwise), a busy timeout (writers wait for each other instead of failing at once)
and ``synchronous=FULL`` (a committed label survives a power cut, not only a process kill).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, cast

from sqlalchemy import CursorResult, Engine, Executable, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool

SQLITE_BUSY_TIMEOUT_MS = 30_000


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def is_memory_sqlite(url: str) -> bool:
    if not is_sqlite(url):
        return False
    database = make_url(url).database
    return database in (None, "", ":memory:") or (database or "").startswith("file::memory:")


def create_db_engine(url: str, *, echo: bool = False) -> Engine:
    """An engine for ``url`` (any SQLAlchemy URL); SQLite gets the pragmas described above."""
    if not is_sqlite(url):
        return create_engine(url, echo=echo, pool_pre_ping=True)
    memory = is_memory_sqlite(url)
    kwargs: dict[str, Any] = {
        # Sessions are used from FastAPI's thread pool and the job worker thread.
        "connect_args": {"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000},
    }
    if memory:
        kwargs["poolclass"] = StaticPool  # one shared connection, else every connection is a new DB
    engine = create_engine(url, echo=echo, **kwargs)

    @event.listens_for(engine, "connect")
    def _set_sqlite_pragmas(dbapi_connection: Any, connection_record: Any) -> None:
        cursor = dbapi_connection.cursor()
        try:
            if not memory:
                cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA synchronous=FULL")
        finally:
            cursor.close()

    return engine


def create_session_factory(engine: Engine) -> sessionmaker[Session]:
    # expire_on_commit=False: objects stay readable after commit (responses are built from them).
    return sessionmaker(bind=engine, expire_on_commit=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """One transaction: commit on success, roll back on any exception, always close."""
    session = factory()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def execute_update(session: Session, statement: Executable) -> int:
    """Execute an UPDATE/DELETE and return the number of rows it matched."""
    return cast(CursorResult[Any], session.execute(statement)).rowcount
