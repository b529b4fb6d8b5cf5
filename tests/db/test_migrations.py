"""Migrations and models agree, and the migrations run both ways."""

from __future__ import annotations

from pathlib import Path

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from db.migrate import current_revision, downgrade, head_revision, upgrade_to_head
from db.models import Base
from db.session import create_db_engine


def _diffs(url: str) -> list:
    engine = create_db_engine(url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True})
            return compare_metadata(context, Base.metadata)
    finally:
        engine.dispose()


def _tables(url: str) -> set[str]:
    engine = create_db_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_upgraded_database_matches_models(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    assert current_revision(url) is None
    assert upgrade_to_head(url) == head_revision()
    assert _diffs(url) == []
    assert _tables(url) == set(Base.metadata.tables) | {"alembic_version"}


def test_upgrade_downgrade_upgrade(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade_to_head(url)
    upgrade_to_head(url)  # idempotent
    downgrade(url, "base")
    assert current_revision(url) is None
    assert _tables(url) == {"alembic_version"}
    upgrade_to_head(url)
    assert current_revision(url) == head_revision()
    assert _diffs(url) == []
