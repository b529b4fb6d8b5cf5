"""Alembic environment: the target metadata is ``db.models``; SQLite needs batch mode.

Used programmatically by ``db.migrate`` (which may hand over an open connection in
``config.attributes["connection"]``) and by the ``alembic`` command with the repository's
``alembic.ini``.
"""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context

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


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        context.configure(connection=connection, **CONFIGURE_OPTIONS)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = create_db_engine(_database_url())
    try:
        with engine.connect() as connection:
            context.configure(connection=connection, **CONFIGURE_OPTIONS)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
