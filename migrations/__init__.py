"""Alembic migrations of the knotlab database (configured programmatically by ``db.migrate``)."""
