"""Bring a database to the current schema with Alembic, configured in code (no alembic.ini needed).

``upgrade_to_head(url)`` is what the app runs on start. The ``alembic`` command works too, from
the repository root, with ``alembic.ini`` (``alembic -x url=sqlite:///other.db upgrade head``).
"""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory

import migrations
from db.session import create_db_engine

MIGRATIONS_DIR = Path(migrations.__file__).resolve().parent


def alembic_config(url: str) -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    # ConfigParser interpolation: a literal % in a URL (escaped passwords) must be doubled.
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade_to_head(url: str) -> str:
    """Apply every pending migration to ``url``; returns the head revision now in place."""
    command.upgrade(alembic_config(url), "head")
    revision = current_revision(url)
    assert revision is not None
    return revision


def downgrade(url: str, revision: str) -> None:
    """Downgrade to ``revision`` ("base" drops every table). Destroys data: for tests and repairs."""
    command.downgrade(alembic_config(url), revision)


def head_revision() -> str:
    head = ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()
    assert head is not None
    return head


def current_revision(url: str) -> str | None:
    """The revision stamped in the database, None for an empty (never migrated) one."""
    engine = create_db_engine(url)
    try:
        with engine.connect() as connection:
            return MigrationContext.configure(connection).get_current_revision()
    finally:
        engine.dispose()
