"""Alembic environment: the target metadata is ``db.models``; SQLite needs batch mode.

Batch mode rebuilds a table (copy, drop, rename). With SQLite's foreign keys on, dropping the old
``steps`` table would cascade into its candidates and null its failure states' step ids, so SQLite
migrations run with foreign keys off and end with ``PRAGMA foreign_key_check``.

Used programmatically by ``db.migrate`` (which may hand over an open connection in
``config.attributes["connection"]``) and by the ``alembic`` command with the repository's
``alembic.ini``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from logging.config import fileConfig

from alembic import context
from sqlalchemy.engine import Connection

from db.models import Base
from db.session import create_db_engine

config = context.config
target_metadata = Base.metadata

# Only the command-line tool configures logging; the app keeps its own (uvicorn) logging.
if config.config_file_name is not None and config.attributes.get("configure_logging", True):
    fileConfig(config.config_file_name, disable_existing_loggers=False)

CONFIGURE_OPTIONS = {
    "target_metadata": target_metadata,
    "render_as_batch": True,  # SQLite cannot ALTER most things: rebuild tables in batches
    "compare_type": True,
}


def _database_url() -> str:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option("sqlalchemy.url")
    if not url:
        raise RuntimeError("no database URL: set sqlalchemy.url, pass -x url=URL or a connection")
    return url


def run_migrations_offline() -> None:
    context.configure(
        url=_database_url(),
        literal_binds=True,
        dialect_opts={"paramstyle": "named"},
        **CONFIGURE_OPTIONS,
    )
    with context.begin_transaction():
        context.run_migrations()


@contextmanager
def _sqlite_foreign_keys_off(connection: Connection) -> Iterator[None]:
    if connection.dialect.name != "sqlite":
        yield
        return
    # Outside any database transaction, where SQLite honours it (pysqlite opens none for a PRAGMA);
    # the commit ends SQLAlchemy's autobegun one, so that the migrations get their own.
    connection.exec_driver_sql("PRAGMA foreign_keys=OFF")
    connection.commit()
    try:
        yield
        broken = connection.exec_driver_sql("PRAGMA foreign_key_check").all()
        if broken:
            raise RuntimeError(f"the migration left rows whose foreign keys point nowhere: {broken[:5]}")
    finally:
        connection.rollback()
        connection.exec_driver_sql("PRAGMA foreign_keys=ON")
        connection.commit()


def _run(connection: Connection) -> None:
    with _sqlite_foreign_keys_off(connection):
        context.configure(connection=connection, **CONFIGURE_OPTIONS)
        with context.begin_transaction():
            context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = create_db_engine(_database_url())
    try:
        with engine.connect() as connection:
            _run(connection)
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
